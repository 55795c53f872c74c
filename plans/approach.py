"""Approach, lift and retreat at one leaf, planned and timed as one :class:`Plan`.

Why here: this is where the pieces meet — a goal pose from the leaf model, a joint-space
transit to a stand-off pose, straight tool lines for the approach and the lift, and the contact
rule per segment (the ring may touch the target leaf only while lifting and lowering it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from drivers.interfaces import JointLimits, JointTrajectory
from plans.cartesian import cartesian_path
from plans.collision_world import CollisionWorld
from plans.errors import (
    GoalInCollisionError,
    NoPathError,
    PlanningError,
    PlantModelError,
    TimingError,
    UnreachableError,
)
from plans.kinematics import IKSolver
from plans.motion_check import path_collisions
from plans.plan_file import Plan, PlanSegment, world_digest
from plans.planner import JointPath, JointPlanner, goal_configuration
from plans.timing import TimingSettings, time_path


@dataclass
class ApproachSettings:
    standoff: float = 0.05  # m, TCP this far from the leaf centre along the normal: transit goal
    near: float = 0.02  # m, where the straight approach ends, before contact
    lift: float = 0.03  # m, how far the lift carries the ring past the leaf's rest position
    yaw_candidates_deg: tuple[float, ...] = (0.0, 25.0, -25.0, 50.0, -50.0)
    goal_tries: int = 12  # IK restarts per candidate orientation
    transit_tries: int = 3  # transits planned afresh when the timed one strays into the plant


def leaf_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and upward unit normal of a leaf from points on it (best-fit plane)."""
    P = np.asarray(points, float).reshape(-1, 3)
    if len(P) < 3:
        raise PlantModelError("a leaf frame needs ≥ 3 points")
    c = P.mean(axis=0)
    n = np.linalg.svd(P - c, full_matrices=False)[2][2]
    return c, n if n[2] >= 0 else -n


def tool_pose(centre: np.ndarray, normal: np.ndarray, offset: float, toward: np.ndarray,
              yaw: float = 0.0) -> np.ndarray:
    """TCP pose ``offset`` along ``normal`` from ``centre``: ring parallel to the blade
    (TCP z = normal), handle (TCP x) pointing along ``toward`` projected on the blade,
    turned by ``yaw`` about the normal."""
    n = normal / np.linalg.norm(normal)
    x = toward - (toward @ n) * n
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(n, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    c, s = np.cos(yaw), np.sin(yaw)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, n])
    T[:3, 3] = centre + offset * n
    return T


def leaf_tool_pose(point: np.ndarray, normal: np.ndarray, offset: float, toward: np.ndarray,
                   yaw: float = 0.0, *, tilt: float = 0.0,
                   tilt_axis: np.ndarray | None = None) -> np.ndarray:
    """:func:`tool_pose` at any blade ``point`` (not only the centre), the ring tilted by
    ``tilt`` about ``tilt_axis`` (the leaf's principal axis) — the tool pose set searched by
    plans.primitives when the pose under the centre is blocked."""
    T = tool_pose(np.asarray(point, float), np.asarray(normal, float), offset,
                  np.asarray(toward, float), yaw)
    if tilt and tilt_axis is not None:
        a = np.asarray(tilt_axis, float)
        a = a / np.linalg.norm(a)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * K @ K
        T[:3, :3] = R @ T[:3, :3]
    return T


def approach_goals(world: CollisionWorld, centre, normal, side: str, offset: float,
                   yaws_deg) -> list[np.ndarray]:
    """Candidate TCP poses below (``side='below'``) or above a leaf centre."""
    if side not in ("below", "above"):
        raise ValueError(f"side must be 'below' or 'above', got {side!r}")
    sign = -1.0 if side == "below" else 1.0
    shoulder = world.robot.fk(np.zeros(7), "link_2_r")[:3, 3]
    toward = np.asarray(centre, float) - shoulder
    toward[2] = 0.0
    return [tool_pose(np.asarray(centre, float), np.asarray(normal, float), sign * offset,
                      toward, np.radians(y)) for y in yaws_deg]


@dataclass
class Transit:
    """How the arm gets to a stand-off pose: a joint-space path, then (usually) a straight
    approach along the tool's handle axis from ``retract`` metres back."""

    path: JointPath
    approach: np.ndarray | None  # (N, 7) straight tool line ending at the goal, or None
    T_goal: np.ndarray

    @property
    def q_end(self) -> np.ndarray:
        return self.path.waypoints[-1] if self.approach is None else self.approach[-1]


def plan_transit_to(world: CollisionWorld, planner: JointPlanner, ik: IKSolver, q_start,
                    goals: list[np.ndarray], allowed: frozenset = frozenset(),
                    tries: int = 12, retract: tuple[float, ...] = (0.10, 0.06)) -> Transit:
    """Reach the first goal pose that works, the way an operator would: the tool backed off
    along its handle by one of ``retract`` (m; out of the canopy), joint-space there, then a
    straight line in.  If no straight line is free, plan joint-space to the goal itself.
    Errors: UnreachableError / GoalInCollisionError (no goal has a free IK solution),
    NoPathError (goals are free but no path reaches any of them)."""
    planner.check_start(q_start, allowed)
    errors: list[Exception] = []
    for T in goals:
        try:
            q_goal = goal_configuration(world, ik, T, q_start, allowed, tries)
        except (UnreachableError, GoalInCollisionError) as e:
            errors.append(e)
            continue
        for back in retract:
            T_pre = T.copy()
            T_pre[:3, 3] -= back * T[:3, 0]
            try:
                q_pre = ik.solve(T_pre, q_goal, restarts=6,
                                 accept=lambda q: world.is_valid(q, allowed)).q
                line = cartesian_path(world, ik, q_pre, T, allowed=allowed,
                                      check_step=planner.settings.step)
            except PlanningError as e:
                errors.append(e)
                continue
            try:
                return Transit(planner.plan(q_start, q_pre, allowed), line, T)
            except NoPathError as e:
                errors.append(e)
                break
        try:
            return Transit(planner.plan(q_start, q_goal, allowed), None, T)
        except NoPathError as e:
            errors.append(e)
    for kind in (NoPathError, GoalInCollisionError):
        if any(isinstance(e, kind) for e in errors):
            first = next(e for e in errors if isinstance(e, kind))
            raise kind(f"none of {len(goals)} goal orientations worked; {first}")
    raise UnreachableError(f"none of {len(goals)} goal orientations is reachable: {errors[0]}")


def timed_and_checked(world: CollisionWorld, path: np.ndarray, limits: JointLimits,
                      allowed: frozenset, plant_points: np.ndarray | None,
                      timing: TimingSettings | None, step: float) -> JointTrajectory:
    """Time ``path`` and check the *timed* trajectory (the spline through the checked path,
    sampled as the arm runs it) at ``step``; densify the spline's knots if it strays."""
    st = timing or TimingSettings()
    for _ in range(3):
        traj = time_path(world.robot, path, limits, plant_points=plant_points, settings=st)
        bad = path_collisions(world, traj.positions, step, allowed)
        if not bad:
            return traj
        st = replace(st, densify=st.densify / 3)
    k, _, hits = bad[0]
    raise TimingError(f"the timed trajectory leaves the checked path and touches "
                      f"{', '.join(f'{h.link}–{h.obstacle}' for h in hits[:4])} at "
                      f"t={traj.times[k]:.3f} s")


def plan_leaf_inspection(world: CollisionWorld, planner: JointPlanner, ik: IKSolver, q_start,
                         leaf_id: int, side: str, limits: JointLimits,
                         settings: ApproachSettings | None = None,
                         timing: TimingSettings | None = None) -> Plan:
    """Transit → straight approach → lift (from below; "push" from above: the ring may touch
    the target leaf, nothing else) → lower ("release") → straight retreat, each segment timed
    and its timed trajectory checked under its own contact rule."""
    st = settings or ApproachSettings()
    if world.plant is None:
        raise PlantModelError("the collision world has no plant model")
    leaf = world.obstacle(f"leaf-{leaf_id}")
    centre, normal = leaf_frame(leaf.points)
    touch = frozenset({(link, leaf.name) for link in world.robot.tool_links})
    goals = approach_goals(world, centre, normal, side, st.standoff, st.yaw_candidates_deg)
    pts = world.plant_points()
    # the planner's path is checked at its step; the timed spline through it is checked as the
    # arm runs it and can graze what the path only passed near: then plan another transit (the
    # planner is randomised and time-limited, so which path it returns varies with the load)
    for attempt in range(max(1, st.transit_tries)):
        tr = plan_transit_to(world, planner, ik, q_start, goals, tries=st.goal_tries)
        try:
            transit_traj = timed_and_checked(world, tr.path.waypoints, limits, frozenset(), pts,
                                             timing, planner.settings.step)
            break
        except TimingError:
            if attempt + 1 >= max(1, st.transit_tries):
                raise
    transit, T_std = tr.path, tr.T_goal
    sign = -1.0 if side == "below" else 1.0
    T_near = T_std.copy()
    T_near[:3, 3] = centre + sign * st.near * normal
    T_lift = T_std.copy()
    T_lift[:3, 3] = centre - sign * st.lift * normal
    q = tr.q_end
    approach = cartesian_path(world, ik, q, T_near)
    if tr.approach is not None:
        approach = np.vstack([tr.approach, approach[1:]])
    lift = cartesian_path(world, ik, approach[-1], T_lift, allowed=touch)
    lower = cartesian_path(world, ik, lift[-1], T_near, allowed=touch)
    retreat = cartesian_path(world, ik, lower[-1], T_std)
    segs = []
    press, release = ("lift", "lower") if side == "below" else ("push", "release")
    for name, kind, allowed, path in (("transit", "joint", frozenset(), transit.waypoints),
                                      ("approach", "cartesian", frozenset(), approach),
                                      (press, "cartesian", touch, lift),
                                      (release, "cartesian", touch, lower),
                                      ("retreat", "cartesian", frozenset(), retreat)):
        traj = transit_traj if name == "transit" else timed_and_checked(
            world, path, limits, allowed, pts, timing, planner.settings.step)
        segs.append(PlanSegment(name, kind, allowed, path, traj,
                                checks={"collision_free_step_m": planner.settings.step,
                                        "limits": True}))
    return Plan(world.robot.joint_names, segs, limits, world_digest(world),
                checks={"planner": transit.planner, "planning_time_s": transit.planning_time},
                meta={"leaf_id": int(leaf_id), "side": side})
