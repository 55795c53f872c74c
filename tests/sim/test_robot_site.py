"""The arm at the inspection site: parked clear of everything, the ring lifts a leaf it is under."""

import numpy as np
import pytest

from drivers.interfaces import ContactDetected, JointTrajectory
from sim.station import build_sim_station
from station.station_file import load_station_file


@pytest.fixture()
def station():
    st = build_sim_station(load_station_file().data, plant_name="pp-philodendron")
    st.world.move_plant("inspection")
    with st:
        yield st


def test_parked_arm_touches_nothing(station):
    arm = station.arm
    contacts = arm.env.on_arm_motion(0.0, arm.joint_positions(), arm.link_transforms(),
                                     arm.tcp_pose())
    assert contacts == []


def test_small_motion_from_park_executes(station):
    arm = station.arm
    q0 = arm.joint_positions()
    q1 = q0 + np.deg2rad([5, 0, 0, 0, 0, 0, 0])
    status = arm.execute(JointTrajectory([0.0, 1.0], [q0, q1]))
    np.testing.assert_allclose(status.q, q1, atol=1e-9)


def _tool_under_leaf(station, leaf, below):
    """TCP pose (world) under the leaf centroid, ring parallel to the blade."""
    T_wp = station.world.T_world_plant()
    n = leaf.normal / np.linalg.norm(leaf.normal)
    x = leaf.principal_axis - n * (leaf.principal_axis @ n)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(n, x), n])  # handle (TCP −x) back toward the stem
    T[:3, 3] = leaf.centroid - below * n
    return T_wp @ T


def test_ring_under_a_leaf_lifts_it_and_reports_the_touch(station):
    world, arm = station.world, station.arm
    leaf = max(world.plant.leaves, key=lambda lf: lf.normal[2])  # the flattest blade
    far = arm.link_transforms()  # the rest of the arm stays parked
    names = set()
    for h in np.arange(0.03, -0.03, -0.001):  # from 3 cm below the blade to 3 cm "above" it
        T = _tool_under_leaf(station, leaf, h)
        names |= {c.obj for c in arm.env.on_arm_motion(0.0, None, far, T)}
    assert f"leaf-{leaf.leaf_id}" in names
    assert world.mechanics.deflection(leaf.leaf_id) > np.deg2rad(3)


def test_an_arm_driven_into_the_pot_stops_with_contact(station):
    arm, world = station.arm, station.world
    q0 = arm.joint_positions()
    q1 = q0 + np.deg2rad([70, 0, 0, 0, 0, 0, 0])
    # stand the pot where link 5 will be at q1: the motion must stop when it gets there
    c = arm.link_transforms(q1)["link_5_r"][:3, 3]
    T_world_plant = np.eye(4)
    T_world_plant[:3, 3] = [c[0], c[1], c[2] - 0.05]
    world.T_turntable_plant = np.linalg.inv(world.T_world_turntable("inspection")) @ T_world_plant
    at_start = arm.env.on_arm_motion(0.0, q0, arm.link_transforms(q0), arm.tcp_pose(q0))
    assert not any(ct.obj == "pot" for ct in at_start)
    # leaves and stems may be brushed here; only the pot is off limits
    allowed = tuple(f"leaf-{lf.leaf_id}" for lf in world.plant.leaves) + ("stem",)
    with pytest.raises(ContactDetected) as e:
        arm.execute(JointTrajectory([0.0, 1.0], [q0, q1]), allowed_contacts=allowed)
    assert any(ct.obj == "pot" for ct in e.value.contacts)
    stopped = arm.joint_positions()
    assert 0 < stopped[0] - q0[0] < q1[0] - q0[0]  # it stopped on the way
