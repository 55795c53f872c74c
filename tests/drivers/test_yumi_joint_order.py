"""URDF ↔ controller joint order: joint 7 is third in the URDF and eax_a on the controller."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from drivers import yumi_joint_order as jo
from drivers.config_files import config_path


def test_names_and_index_tables():
    assert jo.URDF_JOINT_NAMES[2] == "joint_7_r"
    assert jo.CONTROLLER_AXIS_NAMES[6] == "eax_a"
    assert jo.AXIS_OF_JOINT["joint_7_r"] == "eax_a"
    assert jo.AXIS_OF_JOINT["joint_3_r"] == "rax_3"
    assert jo.URDF_INDEX_OF_AXIS == (0, 1, 3, 4, 5, 6, 2)
    assert jo.AXIS_INDEX_OF_URDF == (0, 1, 6, 2, 3, 4, 5)


def test_urdf_joint_order_matches_the_urdf_file():
    root = ET.parse(config_path("robots", "yumi_right.urdf")).getroot()
    revolute = [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"]
    assert tuple(revolute) == jo.URDF_JOINT_NAMES


def test_joint_7_lands_in_eax_a():
    q_urdf = np.array([1.0, 2.0, 7.0, 3.0, 4.0, 5.0, 6.0])  # values = joint numbers
    q_ctrl = jo.urdf_to_controller(q_urdf)
    np.testing.assert_array_equal(q_ctrl, [1, 2, 3, 4, 5, 6, 7])
    assert q_ctrl[jo.CONTROLLER_AXIS_NAMES.index("eax_a")] == 7.0
    np.testing.assert_array_equal(jo.controller_to_urdf(q_ctrl), q_urdf)


def test_round_trip_single_and_batch():
    rng = np.random.default_rng(0)
    q = rng.uniform(-3, 3, size=(5, 7))
    np.testing.assert_array_equal(jo.controller_to_urdf(jo.urdf_to_controller(q)), q)
    np.testing.assert_array_equal(jo.urdf_to_controller(jo.controller_to_urdf(q)), q)
    for row in q:
        np.testing.assert_array_equal(jo.controller_to_urdf(jo.urdf_to_controller(row)), row)


def test_mapping_does_not_alias_input():
    q = np.arange(7.0)
    out = jo.urdf_to_controller(q)
    out[0] = 99
    assert q[0] == 0


def test_degrees_and_rapid_jointtarget():
    q = np.radians([10, -20, 30, 40, 50, 60, 70])  # URDF order: joint 7 = 30°
    deg = jo.urdf_rad_to_controller_deg(q)
    np.testing.assert_allclose(deg, [10, -20, 40, 50, 60, 70, 30])
    np.testing.assert_allclose(jo.controller_deg_to_urdf_rad(deg), q)
    text = jo.rapid_jointtarget(q)
    assert text.startswith("[[10.0000,-20.0000,40.0000,50.0000,60.0000,70.0000],[30.0000,9E+09")
    np.testing.assert_allclose(jo.parse_rapid_jointtarget(text), q, atol=1e-6)


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((2, 8)), 1.0])
def test_wrong_shape_is_refused(bad):
    with pytest.raises(ValueError):
        jo.urdf_to_controller(bad)
    with pytest.raises(ValueError):
        jo.controller_to_urdf(bad)
