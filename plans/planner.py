"""Joint-space motion planning with OMPL: collision-free paths between configurations.

Why OMPL with our own motion validator: the sampling planners (RRTConnect by default) are
OMPL's; what a "valid motion" is belongs to us — every state along it checked against the FCL
world under the segment's contact rule, spaced so no robot point moves more than ``step``
(5 mm) between checks.  OMPL's own validator spaces states by a fraction of the joint-space
extent, which says nothing about millimetres at the tool.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from plans.collision_world import CollisionWorld
from plans.errors import (
    GoalInCollisionError,
    ModelError,
    NoPathError,
    StartInCollisionError,
    UnreachableError,
)
from plans.kinematics import IKSolver
from plans.motion_check import motion_valid

PLANNERS = {
    "RRTConnect": og.RRTConnect,
    "RRT": og.RRT,
    "RRTstar": og.RRTstar,
    "PRM": og.PRM,
    "KPIECE1": og.KPIECE1,
    "BKPIECE1": og.BKPIECE1,
    "LBKPIECE1": og.LBKPIECE1,
    "BITstar": og.BITstar,
}

ou.setLogLevel(ou.LOG_WARN)
_seeded = False


def seed_ompl(seed: int) -> None:
    """Seed OMPL's samplers (process-wide; only before the first plan, as OMPL allows)."""
    global _seeded
    if not _seeded:
        ou.RNG.setSeed(int(seed) + 1)  # 0 would mean "random"
        _seeded = True


def reseed_ompl(seed: int) -> None:
    """Restart OMPL's seed generator at ``seed`` whether or not sampling has started.

    Every planner made afterwards draws its samplers' seeds from it, so what is planned next
    no longer depends on what was planned before (OMPL warns that a late seed is not
    deterministic for samplers that already exist; ours are made per plan, so it is)."""
    global _seeded
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) + 1)
    finally:
        ou.setLogLevel(level)
    _seeded = True


@dataclass
class PlannerSettings:
    planner: str = "RRTConnect"
    time_limit: float = 10.0  # s (wall clock) for the planner's solve: a safety cap
    # The solve's budget in planner iterations (None: the time limit alone).  A wall-clock
    # budget makes the answer depend on the machine's load — a transit that plans in 1.5 s on
    # an idle machine fails at 2 s on a busy one, and every choice after it differs — so
    # benches and recipes count iterations; the time limit stays as the cap on a slow machine
    max_iterations: int | None = None
    step: float = 0.005  # m, most any robot point moves between checked states
    simplify_time: float = 0.05  # s of random shortcuts after the greedy pass
    shortcut_tries: int | None = None  # instead: this many random shortcuts tried (counted,
    #                                     for the same reason as max_iterations)
    # OMPL's samplers' seed (process-wide: the first planner made sets it; None: OMPL's own
    # random seed).  Unseeded, two runs of the same bench planned different transits: on
    # pp-philodendron + anthurium a solve took 16 iterations at the median in one and 23.5
    # in the other, and which solves fail could differ
    seed: int | None = 0
    range: float | None = 0.5  # rad, the planners' extension step (None: OMPL's default)

    def __post_init__(self):
        if self.planner not in PLANNERS:
            raise ModelError(f"unknown planner {self.planner!r}; choose one of "
                             f"{', '.join(PLANNERS)}")
        if not (self.step > 0 and self.time_limit > 0):
            raise ModelError("planner step and time limit must be positive")
        for name in ("max_iterations", "shortcut_tries"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and v > 0):
                raise ModelError(f"planner {name} must be a positive integer or None, "
                                 f"got {v!r}")


@dataclass
class JointPath:
    """Joint waypoints (N, 7), linear between them, checked at ``step``."""

    waypoints: np.ndarray
    planner: str
    planning_time: float  # s (wall clock), start/goal checks + OMPL solve + simplification
    checks: dict = field(default_factory=dict)
    planning_cpu: float = 0.0  # s of this process's CPU time for the same (a shared machine)


def _describe(hits) -> str:
    return ", ".join(f"{h.link}–{h.obstacle}" for h in hits[:6])


class _Validator(ob.MotionValidator):
    def __init__(self, si, world: CollisionWorld, step: float, allowed: frozenset):
        super().__init__(si)
        self._scene, self._step, self._allowed = world, step, allowed

    def checkMotion(self, s1, s2, *rest):
        q0 = np.array([s1[i] for i in range(7)])
        q1 = np.array([s2[i] for i in range(7)])
        return motion_valid(self._scene, q0, q1, self._step, self._allowed)


class JointPlanner:
    """Plans in the arm's 7-D joint box; states valid by :meth:`CollisionWorld.is_valid`."""

    def __init__(self, world: CollisionWorld, settings: PlannerSettings | None = None):
        self.scene = world
        self.settings = settings or PlannerSettings()
        self.robot = world.robot
        if self.settings.seed is not None:
            seed_ompl(self.settings.seed)

    def check_start(self, q_start, allowed: frozenset = frozenset()) -> None:
        q = np.asarray(q_start, float)
        if not self.robot.within_limits(q):
            raise StartInCollisionError(f"start configuration {np.round(q, 4).tolist()} is "
                                        f"outside the joint limits")
        hits = self.scene.collisions(q, allowed)
        if hits:
            raise StartInCollisionError(f"start configuration collides: {_describe(hits)}; "
                                        f"nothing planned")

    def plan(self, q_start, q_goal, allowed: frozenset = frozenset()) -> JointPath:
        """A collision-free path from ``q_start`` to ``q_goal`` or a typed error."""
        s = self.settings
        q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
        t0, c0 = time.perf_counter(), time.process_time()
        self.check_start(q_start, allowed)
        if not self.robot.within_limits(q_goal):
            raise GoalInCollisionError("goal configuration is outside the joint limits")
        hits = self.scene.collisions(q_goal, allowed)
        if hits:
            raise GoalInCollisionError(f"goal configuration collides: {_describe(hits)}")
        if motion_valid(self.scene, q_start, q_goal, s.step, allowed):
            path = np.array([q_start, q_goal])  # the straight line is free: no sampling needed
            name = "direct"
        else:
            path = self._ompl(q_start, q_goal, allowed)
            name = s.planner
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        # every straight piece was checked by _Validator / motion_valid at ``step``
        return JointPath(path, name, dt, checks={"collision_free_step_m": s.step,
                                                 "within_limits": True}, planning_cpu=dc)

    def _ompl(self, q_start, q_goal, allowed) -> np.ndarray:
        s = self.settings
        space = ob.RealVectorStateSpace(7)
        b = ob.RealVectorBounds(7)
        for j in range(7):
            b.setLow(j, float(self.robot.lower[j]))
            b.setHigh(j, float(self.robot.upper[j]))
        space.setBounds(b)
        si = ob.SpaceInformation(space)
        world = self.scene

        def valid(state) -> bool:
            return world.is_valid(np.array([state[i] for i in range(7)]), allowed)

        si.setStateValidityChecker(valid)
        mv = _Validator(si, world, s.step, allowed)
        si.setMotionValidator(mv)
        si.setup()
        ss = og.SimpleSetup(si)
        st, gl = space.allocState(), space.allocState()
        for j in range(7):
            st[j], gl[j] = float(q_start[j]), float(q_goal[j])
        ss.setStartAndGoalStates(st, gl)
        planner = PLANNERS[s.planner](si)
        if s.range is not None and hasattr(planner, "setRange"):
            planner.setRange(float(s.range))
        ss.setPlanner(planner)
        t0 = time.perf_counter()
        status = ss.solve(self._termination(t0))
        self.last_solve_s = time.perf_counter() - t0
        if not ss.haveExactSolutionPath():
            within = (f"{s.max_iterations} iterations" if s.max_iterations is not None
                      and self.last_iterations > s.max_iterations else f"{s.time_limit} s")
            raise NoPathError(f"{s.planner}: no collision-free path within {within} "
                              f"({status})")
        p = ss.getSolutionPath()
        out = np.array([[p.getState(i)[j] for j in range(7)] for i in range(p.getStateCount())])
        out[0], out[-1] = q_start, q_goal
        t0 = time.perf_counter()
        out = self.shortcut(out, allowed)
        self.last_simplify_s = time.perf_counter() - t0
        return out

    def _termination(self, t0: float):
        """The solve's stop: ``max_iterations`` planner iterations (OMPL asks the condition
        once per iteration) or ``time_limit`` wall seconds, whichever comes first."""
        s = self.settings
        self.last_iterations = 0
        if s.max_iterations is None:
            return ob.timedPlannerTerminationCondition(float(s.time_limit))
        t_end = t0 + float(s.time_limit)

        def done() -> bool:
            self.last_iterations += 1
            return self.last_iterations > s.max_iterations or time.perf_counter() > t_end

        return ob.PlannerTerminationCondition(done)

    def shortcut(self, path: np.ndarray, allowed: frozenset) -> np.ndarray:
        """Path simplification: greedy string-pulling (from each kept waypoint, jump to the
        furthest one a straight motion reaches), then random shortcuts between points on the
        path until ``simplify_time`` is spent.  Every new motion is checked like the planner's.

        Why not OMPL's simplifier: with our millimetre-spaced motion checks its shortcut passes
        ran ~2 s per path and ignored the time budget; this keeps the same idea within it.
        """
        s = self.settings
        P = np.asarray(path, float)
        out, i = [P[0]], 0
        while i < len(P) - 1:
            for j in range(len(P) - 1, i, -1):
                if j == i + 1 or motion_valid(self.scene, P[i], P[j], s.step, allowed):
                    out.append(P[j])
                    i = j
                    break
        P = np.array(out)
        rng = np.random.default_rng(len(P))
        t_end = time.perf_counter() + s.simplify_time
        tries = 0
        while len(P) > 2 and (tries < s.shortcut_tries if s.shortcut_tries is not None
                              else time.perf_counter() < t_end):
            tries += 1
            a, b = sorted(rng.choice(len(P) - 1, size=2, replace=False))
            if b - a < 1:
                continue
            ta, tb = rng.random(2)
            qa = P[a] + ta * (P[a + 1] - P[a])
            qb = P[b] + tb * (P[b + 1] - P[b])
            old = (np.linalg.norm(qa - P[a + 1]) + np.linalg.norm(P[b] - qb)
                   + np.sum(np.linalg.norm(np.diff(P[a + 1:b + 1], axis=0), axis=1)))
            if np.linalg.norm(qb - qa) < old - 1e-6 and motion_valid(self.scene, qa, qb, s.step,
                                                                      allowed):
                P = np.vstack([P[:a + 1], qa, qb, P[b + 1:]])
        self.last_shortcut_tries = tries
        return P

    def plan_to_pose(self, q_start, T_world_tcp, ik: IKSolver, allowed: frozenset = frozenset(),
                     *, goal_tries: int = 40) -> JointPath:
        """Plan to a tool pose: IK solutions that are collision-free under ``allowed``."""
        self.check_start(q_start, allowed)
        t0 = time.perf_counter()
        q_goal = goal_configuration(self.scene, ik, T_world_tcp, q_start, allowed, goal_tries)
        path = self.plan(q_start, q_goal, allowed)
        path.planning_time = time.perf_counter() - t0
        return path


def goal_configuration(world: CollisionWorld, ik: IKSolver, T_world_tcp, q_seed,
                       allowed: frozenset = frozenset(), tries: int = 40) -> np.ndarray:
    """A collision-free IK solution, or UnreachableError / GoalInCollisionError (the tool
    itself collides at that pose, or every arm solution found collides)."""
    hits = world.tool_collisions(T_world_tcp, allowed)
    if any(h.obstacle == "workspace" for h in hits):
        raise UnreachableError("the tool pose is outside the arm's workspace box "
                               f"(TCP at {np.round(np.asarray(T_world_tcp)[:3, 3], 3).tolist()})")
    if hits:
        raise GoalInCollisionError(f"the tool itself would touch {_describe(hits)} at the goal "
                                   f"pose; no arm configuration can help")
    return ik.solve(T_world_tcp, q_seed, restarts=tries,
                    accept=lambda q: world.is_valid(q, allowed)).q
