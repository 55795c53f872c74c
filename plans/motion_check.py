"""Checking a straight joint-space motion: states close enough that nothing slips between them.

Why measured spacing rather than a joint step: the rule is about the robot's surface, not its
joints — no capsule end of the arm (the ring tool's included) may move more than ``step`` metres
between two checked states.  The interval is bisected until every capsule end moves at most
``step`` between neighbours; the configuration-free bound ``Σ |Δq_j| · lever_j``
(plans/robot_model.py) caps the depth, and is 2–4× more states than needed on its own.
"""

from __future__ import annotations

import numpy as np

from plans.collision_world import CollisionWorld, Hit


def motion_states(robot, q0, q1, step: float) -> np.ndarray:
    """States from ``q0`` (excluded) to ``q1`` (included); between neighbours no capsule end
    (nor the TCP) moves more than ``step``."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    if robot.max_point_motion(q0, q1) <= step:
        return q1[None].copy()
    pts = {0.0: robot.surface_points(q0), 1.0: robot.surface_points(q1)}
    todo, keep = [(0.0, 1.0)], [1.0]
    while todo:
        a, b = todo.pop()
        if _close(robot, q0, q1, a, b, pts, step):
            continue
        m = (a + b) / 2
        pts[m] = robot.surface_points(q0 + m * (q1 - q0))
        keep.append(m)
        todo += [(a, m), (m, b)]
    s = np.array(sorted(keep))
    return q0 + s[:, None] * (q1 - q0)


def _close(robot, q0, q1, a, b, pts, step) -> bool:
    """Neighbours ``a``, ``b`` (fractions of the motion) are close enough: the joint bound says
    so, or (on short intervals, where the motion is nearly straight) the measured points do."""
    if robot.max_point_motion(q0 + a * (q1 - q0), q0 + b * (q1 - q0)) <= step:
        return True
    return b - a < 0.25 and float(np.max(np.linalg.norm(pts[b] - pts[a], axis=1))) <= step


def motion_valid(world: CollisionWorld, q0, q1, step: float,
                 allowed: frozenset = frozenset()) -> bool:
    """Whether the straight motion ``q0`` → ``q1`` is valid (``q0`` taken as valid).

    Coarse to fine: the end, then midpoints level by level, each state checked as it is made,
    so a blocked motion is usually rejected after a few states.
    """
    robot = world.robot
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    ok, p1 = world.check_state(q1, allowed)
    if not ok:
        return False
    if robot.max_point_motion(q0, q1) <= step:
        return True
    pts = {0.0: robot.surface_points(q0), 1.0: p1}
    level = [(0.0, 1.0)]
    while level:
        nxt = []
        for a, b in level:
            if _close(robot, q0, q1, a, b, pts, step):
                continue
            m = (a + b) / 2
            ok, pts[m] = world.check_state(q0 + m * (q1 - q0), allowed)
            if not ok:
                return False
            nxt += [(a, m), (m, b)]
        level = nxt
    return True


def path_collisions(world: CollisionWorld, path: np.ndarray, step: float,
                    allowed: frozenset = frozenset()) -> list[tuple[int, np.ndarray, list[Hit]]]:
    """Every checked state along the piecewise-linear ``path`` that is invalid:
    ``(segment index, q, hits)``; limits are reported as a hit on ``"joint-limits"``."""
    bad = []
    P = np.atleast_2d(np.asarray(path, float))
    states = [(0, P[0])] + [(k, q) for k in range(len(P) - 1)
                            for q in motion_states(world.robot, P[k], P[k + 1], step)]
    for k, q in states:
        if not world.robot.within_limits(q):
            bad.append((k, q, [Hit("arm", "joint-limits")]))
            continue
        hits = world.collisions(q, allowed)
        if hits:
            bad.append((k, q, hits))
    return bad


def checked_state_count(robot, path: np.ndarray, step: float) -> int:
    P = np.atleast_2d(np.asarray(path, float))
    return 1 + sum(len(motion_states(robot, P[k], P[k + 1], step)) for k in range(len(P) - 1))


def max_tool_spacing(robot, path: np.ndarray, step: float) -> float:
    """Largest TCP displacement between consecutive checked states (measured, metres)."""
    P = np.atleast_2d(np.asarray(path, float))
    Q = [P[0]] + [q for k in range(len(P) - 1) for q in motion_states(robot, P[k], P[k + 1], step)]
    X = robot.tcp_position_batch(np.array(Q))
    return float(np.max(np.linalg.norm(np.diff(X, axis=0), axis=1))) if len(X) > 1 else 0.0
