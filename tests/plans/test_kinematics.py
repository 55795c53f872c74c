import numpy as np
import pytest

from drivers.ring_tool import load_ring_tool_config
from plans.errors import UnreachableError
from plans.kinematics import IKSolver, pose_error


def test_fk_reproduces_the_check_value_from_the_facts(base_robot):
    # ../shared/facts/yumi.md: flange at q=0 about (0.5685, 0.0059, 0.4146) m in yumi_body
    p = base_robot.fk(np.zeros(7), "gripper_r_base")[:3, 3]
    assert np.linalg.norm(p - [0.5685, 0.0059, 0.4146]) < 0.0005
    j2 = base_robot.fk(np.zeros(7), "link_2_r")[:3, 3]
    assert np.linalg.norm(p - j2) == pytest.approx(0.474, abs=0.001)


def test_tcp_is_the_ring_tool_offset_from_the_flange(base_robot):
    q = np.array([0.3, -0.7, 0.2, 0.4, -0.3, 0.6, 0.1])
    T = np.linalg.inv(base_robot.fk(q, "gripper_r_base")) @ base_robot.fk(q)
    np.testing.assert_allclose(T, load_ring_tool_config()["T_flange_tcp"], atol=1e-9)


def test_base_pose_moves_everything(robot, base_robot):
    q = np.array([0.1, -0.5, 0.3, -0.2, 0.4, 0.2, -0.1])
    np.testing.assert_allclose(robot.fk(q), robot.T_world_base @ base_robot.fk(q), atol=1e-12)


def test_jacobian_matches_finite_differences(robot):
    q = np.array([0.2, -0.8, 0.5, -0.6, 0.7, 0.3, -0.4])
    J = robot.jacobian(q)
    eps = 1e-6
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = eps
        T0, T1 = robot.fk(q - dq), robot.fk(q + dq)
        v = (T1[:3, 3] - T0[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(J[:3, j], v, atol=1e-6)
        dR = T1[:3, :3] @ T0[:3, :3].T
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2
        np.testing.assert_allclose(J[3:, j], w / (2 * eps), atol=1e-5)


def test_ik_round_trip_on_sampled_reachable_poses(robot):
    ik = IKSolver(robot, seed=1)
    rng = np.random.default_rng(7)
    ok = 0
    for _ in range(40):
        T = robot.fk(rng.uniform(robot.lower, robot.upper))
        res = ik.solve(T)
        pe, re = pose_error(robot.fk(res.q), T)
        assert robot.within_limits(res.q)
        ok += pe <= 0.0005 and re <= np.radians(0.1)
    assert ok >= 39  # the bench measures ≥ 99 % on 1000 poses


def test_preferred_arm_angle_picks_the_elbow(robot):
    q = np.array([0.0, -1.0, 0.0, -0.8, 0.0, 0.6, 0.0])
    T = robot.fk(q)
    k = robot.arm_angle_index
    got = []
    for pref in (-0.6, 0.6):
        res = IKSolver(robot, arm_angle=pref, settle_iterations=60, seed=0).solve(T, q_seed=q)
        assert pose_error(robot.fk(res.q), T)[0] < 1e-4
        got.append(res.q[k])
    # the self-motion is pulled toward each preference, so the two solutions differ that way
    assert got[0] < got[1] - 0.1


def test_unreachable_pose_is_a_typed_clear_error(robot):
    T = robot.fk(np.zeros(7))
    T[:3, 3] += [1.5, 0.0, 0.0]
    with pytest.raises(UnreachableError, match="no configuration within the joint limits"):
        IKSolver(robot, restarts=3).solve(T)


def test_lever_bound_holds_for_every_capsule_end(robot):
    rng = np.random.default_rng(0)
    for _ in range(50):
        q0 = rng.uniform(robot.lower, robot.upper)
        q1 = np.clip(q0 + rng.normal(scale=0.05, size=7), robot.lower, robot.upper)
        moved = np.linalg.norm(robot.surface_points(q1) - robot.surface_points(q0), axis=1)
        assert moved.max() <= robot.max_point_motion(q0, q1) + 1e-12
