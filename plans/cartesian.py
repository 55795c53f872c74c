"""Straight tool segments (approach, lift, retreat): IK along a line, then verified.

Why not joint-space planning here: near the leaf the tool must move along a known line (up
under the blade, straight back out), so the path is fixed in Cartesian space and only the
joints are solved, each from the previous solution so the arm never flips configuration.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from plans.collision_world import CollisionWorld
from plans.errors import CartesianPathError
from plans.kinematics import POSITION_TOL, ROTATION_TOL, IKSolver, pose_error
from plans.motion_check import motion_states


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose ``s`` of the way from ``T0`` to ``T1``: position linear, rotation along the geodesic."""
    R = T0[:3, :3] @ pin.exp3(s * pin.log3(T0[:3, :3].T @ T1[:3, :3]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    return T


def cartesian_path(world: CollisionWorld, ik: IKSolver, q_start, T_goal, *,
                   allowed: frozenset = frozenset(), step: float = 0.004,
                   rot_step: float = np.radians(1.0), max_joint_step: float = 0.1,
                   check_step: float = 0.005, line_tolerance: float = 0.001) -> np.ndarray:
    """Joint waypoints (N, 7) moving the TCP from its pose at ``q_start`` straight to ``T_goal``.

    Verified: every waypoint within IK tolerance of the line, no joint jumping more than
    ``max_joint_step`` between waypoints, the TCP between waypoints (joint-linear motion) within
    ``line_tolerance`` of the line, and every state at ``check_step`` spacing valid under
    ``allowed``.  Any failure raises :class:`CartesianPathError` naming where along the line.
    """
    robot = world.robot
    q = np.asarray(q_start, dtype=np.float64)
    T0 = robot.fk(q)
    T1 = np.asarray(T_goal, dtype=np.float64)
    dist, ang = pose_error(T0, T1)
    n = max(1, int(np.ceil(max(dist / step, ang / rot_step))))
    if not world.is_valid(q, allowed):
        hits = world.collisions(q, allowed)
        raise CartesianPathError(f"straight segment starts in collision: "
                                 f"{', '.join(f'{h.link}–{h.obstacle}' for h in hits[:4])}")
    out = [q]
    for k in range(1, n + 1):
        s = k / n
        T = interpolate_pose(T0, T1, s)
        q_next, pe, re, _ = ik._descend(ik._target(T), q.copy(), null_gain=0.0)
        where = f"at {s * 100:.0f}% of the {dist * 1000:.0f} mm line"
        if pe > POSITION_TOL or re > ROTATION_TOL:
            raise CartesianPathError(f"IK fails {where} ({pe * 1000:.2f} mm, "
                                     f"{np.degrees(re):.3f}° off): out of reach or at a limit")
        jump = float(np.max(np.abs(q_next - q)))
        if jump > max_joint_step:
            raise CartesianPathError(f"joint jump of {jump:.3f} rad {where}: the arm would "
                                     f"change configuration (singularity or limit)")
        mid = robot.fk((q + q_next) / 2)[:3, 3]
        a, b = T0[:3, 3], T1[:3, 3]
        ab = b - a
        u = np.clip((mid - a) @ ab / max(ab @ ab, 1e-18), 0, 1)
        off = float(np.linalg.norm(mid - (a + u * ab)))
        if off > line_tolerance:
            raise CartesianPathError(f"the TCP strays {off * 1000:.2f} mm from the line {where}")
        for qs in motion_states(robot, q, q_next, check_step):
            if not world.is_valid(qs, allowed):
                hits = world.collisions(qs, allowed)
                raise CartesianPathError(
                    f"collision {where}: "
                    f"{', '.join(f'{h.link}–{h.obstacle}' for h in hits[:4]) or 'joint limit'}")
        out.append(q_next)
        q = q_next
    return np.array(out)
