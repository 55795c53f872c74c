import numpy as np
import pytest

from drivers.interfaces import JointLimits, JointTrajectory
from plans.errors import TimingError
from plans.timing import TimingSettings, limit_violations, time_path


@pytest.fixture()
def path(home, work_q):
    mid = (home + work_q) / 2 + np.array([0.3, 0.0, -0.2, 0.1, 0.0, 0.2, 0.0])
    return np.array([home, mid, work_q])


def _derivatives(traj: JointTrajectory):
    t, Q = traj.times, traj.positions
    V = np.diff(Q, axis=0) / np.diff(t)[:, None]
    tv = (t[1:] + t[:-1]) / 2
    A = np.diff(V, axis=0) / np.diff(tv)[:, None]
    return V, A


def test_timed_path_respects_velocity_and_acceleration_limits(robot, path, limits):
    traj = time_path(robot, path, limits)
    np.testing.assert_allclose(traj.positions[0], path[0], atol=1e-12)
    np.testing.assert_allclose(traj.positions[-1], path[-1], atol=1e-12)
    assert np.max(np.diff(traj.times)) <= 1 / 250 + 1e-12
    V, A = _derivatives(traj)
    assert np.all(np.abs(V) <= limits.velocity * (1 + 1e-9))
    assert np.all(np.abs(A) <= limits.acceleration * (1 + 1e-9))
    # it is time-optimal-ish: some joint gets near its velocity or acceleration limit
    assert max(np.max(np.abs(V) / limits.velocity), np.max(np.abs(A) / limits.acceleration)) > 0.8
    assert limit_violations(traj, limits) == []


def test_the_simulated_arm_accepts_the_timed_trajectory(robot, path, limits, site, home):
    from sim.arm import SimArm  # the arm twin's own pre-motion check, as the station runs it

    arm = SimArm(T_world_base=site.T_world_base, q0=home, speed_scale=site.speed_scale,
                 acceleration=site.acceleration)
    arm.validate(time_path(robot, path, limits))


def test_slower_near_the_plant(robot, path, limits):
    far = time_path(robot, path, limits)
    tcp = robot.tcp_position_batch(path)
    near_pts = np.vstack([tcp + [0.0, 0.0, 0.03] for _ in range(1)])  # plant 3 cm above the TCP
    st = TimingSettings(near_scale=0.25)
    near = time_path(robot, path, limits, plant_points=near_pts, settings=st)
    assert near.times[-1] > far.times[-1] * 1.2
    # where the TCP is within near_distance of the plant, joints move ≤ near_scale × limit
    V, _ = _derivatives(near)
    mid_q = (near.positions[1:] + near.positions[:-1]) / 2
    X = robot.tcp_position_batch(mid_q)
    d = np.min(np.linalg.norm(X[:, None] - near_pts[None], axis=2), axis=1)
    close = d < st.near_distance - 0.002
    assert close.any()
    assert np.all(np.abs(V[close]) <= limits.velocity * st.near_scale * 1.05)


def test_limit_violations_are_found(limits):
    t = np.linspace(0, 0.1, 26)
    Q = np.zeros((26, 7))
    Q[:, 0] = np.linspace(0, 1.0, 26)  # 10 rad/s, far over the limit
    assert any("velocity" in v for v in limit_violations(JointTrajectory(t, Q), limits))


def test_a_path_that_does_not_move_cannot_be_timed(robot, home, limits):
    with pytest.raises(TimingError):
        time_path(robot, np.array([home, home]), limits)


def test_limits_must_be_given_per_joint(robot, path):
    bad = JointLimits(robot.lower, robot.upper, np.full(7, 1.0), np.full(7, 2.0))
    traj = time_path(robot, path, bad)
    assert limit_violations(traj, bad) == []


def test_a_path_along_a_joint_limit_stays_within_it(robot, home, limits):
    q1 = home.copy()
    q1[4] = robot.upper[4]  # joint_4_r on its upper limit for the middle of the path
    q2 = q1.copy()
    q2[0] += 0.4
    q3 = q2.copy()
    q3[4] -= 0.5
    traj = time_path(robot, np.array([home, q1, q2, q3]), limits)
    assert np.all(traj.positions <= limits.upper + 1e-12)
    assert limit_violations(traj, limits) == []
