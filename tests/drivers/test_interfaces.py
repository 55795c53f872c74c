"""Value types of the device interfaces refuse nonsense at construction."""

import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics, JointTrajectory


def test_intrinsics_validation_and_scaling():
    K = CameraIntrinsics(1280, 720, 532.4, 532.4, 640.0, 360.0)
    s = K.scaled(640, 360)
    assert (s.fx, s.cx, s.cy) == (266.2, 320.0, 180.0)
    with pytest.raises(ValueError, match="positive"):
        CameraIntrinsics(-640, 360, 266.0, 266.0, 320.0, 180.0)
    with pytest.raises(ValueError, match="focal"):
        CameraIntrinsics(640, 360, 0.0, 266.0, 320.0, 180.0)
    with pytest.raises(ValueError, match="5 coefficients"):
        CameraIntrinsics(640, 360, 266.0, 266.0, 320.0, 180.0, (0.1, 0.0))


@pytest.mark.parametrize("times, positions, match", [
    ([0.0], [[0.0] * 7], "at least two"),
    ([0.1, 0.2], [[0.0] * 7] * 2, "start at 0"),
    ([0.0, 0.0], [[0.0] * 7] * 2, "increase"),
    ([0.0, 1.0], [[0.0] * 7], "one time per waypoint"),
    ([0.0, 1.0], [[0.0] * 6 + [np.nan]] * 2, "finite"),
])
def test_trajectory_validation(times, positions, match):
    with pytest.raises(ValueError, match=match):
        JointTrajectory(times, positions)
