"""Choosing π = (θ, lift/push, d, φ, approach) for one leaf: the most predicted view coverage
among the choices a collision-free plan exists for; the paper's heuristic as a baseline mode.

Why predict first, plan second: a coverage prediction (a render of the twin) is cheaper than a
full plan (IK, joint path, straight lines, timing), and the leaf's motion — hence the coverage —
does not depend on where along the ring's pose set the plan ends up.  So candidates (θ, lift
angle β, φ) are ranked by predicted coverage and planned in that order; the first that plans is
the choice.  A leaf no candidate plans for is a :class:`Skip` with the reason.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from drivers.interfaces import CameraIntrinsics, JointLimits
from plans.collision_world import CollisionWorld
from plans.errors import PlanningError, PlantModelError
from plans.kinematics import IKSolver
from plans.plan_file import Plan
from plans.planner import JointPlanner, PlannerSettings
from plans.primitives import (
    SIDES,
    LeafModel,
    Manipulation,
    PlanningContext,
    ReachCache,
    ToolPlacement,
    alignment_angle,
    alignment_angles,
    contact_pose,
    hidden_side,
    leaf_model,
    paper_distance,
    placement_grid,
    placement_set,
    plan_primitives,
    press_tool_check,
    push_ratio,
    rank_placements,
    ring_side,
    target_contacts,
)
from plans.robot_model import RobotModel
from plans.site import InspectionSite
from plans.twin_adapter import plant_obstacles_from_twin

MODES = ("auto", "lift", "push", "paper")
PAPER_PHI = np.radians(30.0)
MIN_LEVER = 0.3  # × leaf length: the closest to the hinge an arc's contact point may be


@dataclass
class PolicySettings:
    eps: float = np.radians(15.0)  # alignment tolerance ε: θ within θ* ± ε
    n_angles: int = 3
    betas_deg: tuple[float, ...] = (10.0, 20.0, 30.0, 45.0)  # leaf turn about its hinge
    phi_factors: tuple[float, ...] = (1.0, 0.7)  # tool turn φ = factor · β (1: stays parallel)
    max_beta_deg: float = 55.0  # below the sim's 60–80° break angles with margin; a real leaf
    #                            breaks somewhere there too
    max_placements: int = 8  # placements planned (past the cheap tool check) per candidate
    sweep_checks: int = 300  # best-ranked placements whose ring sweep is checked per candidate
    # Clearance of the arm at the target (slide in, press, release, retreat) vs the site's 10 mm
    # in transit: the twin's surfaces are within ~4 mm of the true ones on sampled twins and
    # the plant's registration adds ~2 mm (independent: √(4² + 2²) ≈ 4.5 mm); 5 mm keeps the
    # arm and the ring off the neighbours and stems under that error, while the ring itself
    # may touch the target blade (and its petiole).  10 mm everywhere left most leaves of a
    # rosette without a plan.
    near_clearance: float = 0.005
    time_budget_s: float = 60.0  # CPU seconds of planning per leaf, all candidates
    candidates_planned: int = 10  # at most this many (θ, β, φ) candidates planned per choice
    min_predicted: float = 0.05  # below this prediction a candidate is not tried (a leaf
    #                               whose best is below it is skipped)
    # the ring pushes along the blade normal: a blade point whose motion about the hinge is
    # less than this share along the normal would slide along the ring, not turn
    min_push_ratio: float = 0.1
    # the ring poses searched (plans.primitives.placement_set): offsets along q_i (× length)
    # and tilts about it.  +0.2/+0.3 L toward the tip and tilted rings slipped more often in
    # offline strokes of the planner's poses through the simulator's leaf mechanics (the true
    # blade droops and narrows toward its tip; a tilted ring meets one margin first), so the
    # ranking puts them last; they stay in the set because on crowded plants (the peppers)
    # they are often the only poses the tool fits in, and a leaf skipped is surely not seen
    offsets: tuple[float, ...] = (0.0, -0.1, 0.1, -0.2, 0.2, -0.3, 0.3)
    tilts_deg: tuple[float, ...] = (0.0, 10.0, -10.0)


@dataclass
class InspectionParams:
    """π: the plate angle, the tool placement (lift/push side and approach), the manipulation."""

    theta: float
    placement: ToolPlacement
    manipulation: Manipulation
    beta: float  # predicted leaf turn about its hinge, rad (+ lifts the tip)

    @property
    def primitive(self) -> str:
        return self.manipulation.kind

    def to_json(self) -> dict:
        return {"theta_rad": self.theta, "primitive": self.primitive, "beta_rad": self.beta,
                "placement": self.placement.to_json(),
                "manipulation": self.manipulation.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> InspectionParams:
        return cls(float(d["theta_rad"]), ToolPlacement.from_json(d["placement"]),
                   Manipulation.from_json(d["manipulation"]), float(d["beta_rad"]))


def _stems_with_lines(twin):
    """The twin with every stem given a centre line: one without (too few points for a
    skeleton) gets the segment its points span along their main axis, radius their spread —
    an obstacle is kept, not dropped."""
    from dataclasses import replace as _replace

    from reconstruction.twin.model import Polyline

    fixed = []
    for c in twin.components:
        if c.cls in ("side_stem", "main_stem") and (c.polyline is None
                                                     or len(c.polyline.points) < 2):
            P = np.asarray(c.points, float).reshape(-1, 3)
            if len(P) < 2:
                continue  # nothing there to model (and nothing the twin says is there)
            m = P.mean(0)
            u = np.linalg.svd(P - m, full_matrices=False)[2][0]
            s = (P - m) @ u
            off = P - m - np.outer(s, u)
            r = max(float(np.percentile(np.linalg.norm(off, axis=1), 90)), 0.002)
            ends = np.array([m + s.min() * u, m + s.max() * u])
            c = _replace(c, polyline=Polyline(ends, np.array([r, r])))
        fixed.append(c)
    return _replace(twin, components=fixed)


@dataclass(frozen=True)
class Candidate:
    theta: float
    kind: str
    beta: float
    phi_factor: float
    path: str  # "arc" | "line"
    predicted: float = float("nan")
    hinge: int = 0  # hinge hypothesis (LeafModel.hinges)
    side: str = "underside"  # the side hidden at θ (what the motion must show)

    def key(self) -> tuple:
        return (round(self.theta, 6), self.kind, round(self.beta, 6), self.phi_factor, self.path,
                self.hinge)


@dataclass
class InspectionChoice:
    leaf_id: int
    mode: str
    params: InspectionParams
    plan: Plan
    side: str  # hidden side aimed at: "underside" | "top"
    predicted_coverage: float
    prediction: object | None = None  # plans.coverage.CoveragePrediction
    notes: list[str] = field(default_factory=list)
    candidate: Candidate | None = None
    prefer: dict = field(default_factory=dict)  # θ → placement that planned (for a retry)


@dataclass
class Skip:
    leaf_id: int
    reason: str
    details: dict = field(default_factory=dict)


@dataclass
class InspectionContext:
    """Everything the inspection of any leaf needs, built once after registering.

    ``registration``: reconstruction.registration.PlantRegistration (or anything with
    T_cam_plant(θ), T_cam_turntable0, T_turntable_plant); ``T_base_cam`` from the hand-eye
    calibration; ``predict`` / ``motion`` default to plans.coverage's predict_coverage and
    LeafMotion; ``contact_names(leaf_id)`` the contacts the arm may make while it lifts or
    pushes (``link:object`` patterns; default: the tool on any leaf — a real arm senses force,
    not names; a bench may narrow it to the target's simulated leaf)."""

    twin: object
    registration: object
    T_base_cam: np.ndarray
    intrinsics: CameraIntrinsics
    site: InspectionSite
    robot: RobotModel
    limits: JointLimits
    q_park: np.ndarray
    seed: int = 0
    settings: PolicySettings = field(default_factory=PolicySettings)
    planner_settings: PlannerSettings = field(default_factory=lambda: PlannerSettings(
        time_limit=2.0))
    predict: object | None = None
    motion: object | None = None
    measure: object | None = None  # default plans.coverage_image.measure_coverage
    contact_names: object | None = None
    planning: PlanningContext | None = None

    def __post_init__(self):
        self.T_base_cam = np.asarray(self.T_base_cam, float)
        self.q_park = np.asarray(self.q_park, float)
        self.obstacles = plant_obstacles_from_twin(_stems_with_lines(self.twin))
        if self.planning is None:
            world = CollisionWorld(self.robot, self.site.obstacles,
                                   clearance=self.site.clearance,
                                   self_clearance=self.site.self_clearance,
                                   workspace=self.site.workspace)
            near = world.with_clearance(min(self.settings.near_clearance, world.clearance))
            self.planning = PlanningContext(world, JointPlanner(world, self.planner_settings),
                                            IKSolver(self.robot, seed=self.seed), self.limits,
                                            self.site.T_world_base, near_scene=near)
        self._angle = None
        self.reach_caches: dict = {}  # (leaf id, θ) → plans.primitives.ReachCache
        self.ranked: dict = {}  # (leaf id, θ, side) → ranked placements
        if self.predict is None or self.motion is None:
            try:
                from plans import coverage
            except ImportError as e:
                raise PlantModelError(f"no coverage predictor: plans.coverage is missing ({e}); "
                                      f"pass predict= and motion=") from None
            self.predict = self.predict or coverage.predict_coverage
            self.motion = self.motion or coverage.LeafMotion
        if self.measure is None:
            try:
                from plans.coverage_image import measure_coverage
            except ImportError as e:
                raise PlantModelError(f"no coverage measurement: plans.coverage_image is "
                                      f"missing ({e}); pass measure=") from None
            self.measure = measure_coverage
        if self.contact_names is None:  # the tool may touch leaves; the arm cannot name them
            touch = tuple(f"{link}:leaf-*" for link in self.robot.tool_links)
            self.contact_names = lambda i: touch

    def T_cam_plant(self, theta: float) -> np.ndarray:
        return np.asarray(self.registration.T_cam_plant(theta), float)

    def T_world_plant(self, theta: float) -> np.ndarray:
        """The plant in the planner's world at plate angle θ, stood upright (the pot stands on
        the plate: registration noise in its tilt is dropped, the yaw and position kept)."""
        T = self.site.T_world_base @ self.T_base_cam @ self.T_cam_plant(theta)
        x = T[:3, 0].copy()
        x[2] = 0.0
        x /= np.linalg.norm(x)
        out = np.eye(4)
        out[:3, :3] = np.column_stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]])
        out[:3, 3] = T[:3, 3]
        return out

    def set_angle(self, theta: float) -> np.ndarray:
        """Put the plant at plate angle θ in the planner's worlds (the transit's and the one at
        the target)."""
        T = self.T_world_plant(theta)
        if self._angle is None or abs(self._angle - theta) > 1e-9:
            self.planning.scene.set_plant(self.obstacles, T)
            if self.planning.near_scene is not None:
                self.planning.near_scene.set_plant(self.obstacles, T)
            self._angle = float(theta)
        return T


def primitive_for(side: str) -> str:
    """The primitive that turns the hidden ``side`` toward the camera (the contract's rule)."""
    return "lift" if side == "underside" else "push"


def motion_for(ctx: InspectionContext, leaf: LeafModel, beta: float):
    """The planned leaf motion (about ``leaf.hinge``: pick the hypothesis first)."""
    return ctx.motion(hinge=np.asarray(leaf.hinge, float), axis=leaf.hinge_axis,
                      angle=float(beta))


def predict(ctx: InspectionContext, leaf: LeafModel, theta: float, beta: float, side: str):
    return ctx.predict(ctx.twin, leaf.leaf_id, motion_for(ctx, leaf, beta),
                       ctx.T_cam_plant(theta), ctx.intrinsics, side, masks=False)


def candidates(ctx: InspectionContext, leaf: LeafModel, mode: str, exclude=frozenset(),
               min_beta: float = 0.0, hinge: int = 0) -> list[tuple[Candidate, object]]:
    """Candidates with their predictions under hinge hypothesis ``hinge``, best predicted
    first (ties: gentler).  Ours: θ within ±ε of both alignments (tip away from the lens, the
    paper's, and tip toward it), the hidden side at each θ, lift and push (auto), lift angles β,
    tool turns φ.  Paper: θ*, the primitive for the side hidden there, the paper's d, fixed φ."""
    st = ctx.settings
    leaf = leaf.with_hinge(hinge)
    out = []
    if mode == "paper":
        th = alignment_angle(ctx.registration, leaf)
        side = hidden_side(leaf, ctx.T_cam_plant(th))
        kind = primitive_for(side)
        m = Manipulation(kind, paper_distance(leaf.length), PAPER_PHI, "line")
        beta = m.leaf_angle(leaf, 0.0)
        c = Candidate(th, kind, beta, 0.0, "line", hinge=hinge, side=side)
        if c.key() not in exclude:
            p = predict(ctx, leaf, th, beta, side)
            out.append((replace(c, predicted=float(p.coverage)), p))
        return out
    kinds = ("lift", "push") if mode == "auto" else (mode,)
    for toward in (False, True):
        for th in alignment_angles(ctx.registration, leaf, st.eps, st.n_angles, toward):
            side = hidden_side(leaf, ctx.T_cam_plant(th))
            for kind in kinds:
                sign = 1.0 if kind == "lift" else -1.0
                for b in st.betas_deg:
                    if b > st.max_beta_deg or np.radians(b) < min_beta - 1e-9:
                        continue
                    beta = sign * np.radians(b)
                    p = None
                    for f in st.phi_factors:
                        c = Candidate(th, kind, beta, f, "arc", hinge=hinge, side=side)
                        if c.key() in exclude:
                            continue
                        if p is None:
                            p = predict(ctx, leaf, th, beta, side)
                        out.append((replace(c, predicted=float(p.coverage)), p))
    out.sort(key=lambda cp: (-round(cp[0].predicted, 2), abs(cp[0].beta), -cp[0].phi_factor))
    return out


def placements_for(ctx: InspectionContext, leaf_world: LeafModel, mode: str, kind: str,
                   theta: float) -> list[ToolPlacement]:
    """The tool poses to plan from, best first.  Paper: under/over the centre, 5 cm off, the
    planner's five ring turns.  Ours: the searched set (plans.primitives.placement_set: along
    and across the blade, the handle from any side, tilts, stand-offs) with the tool alone free
    at every pose, ranked (rank_placements); cached per leaf, θ and side."""
    if mode == "paper":
        return placement_grid(leaf_world, SIDES[kind], offsets=(0.0,), tilts_deg=(0.0,),
                              standoffs=(0.05,))
    # the ring comes from the side its blade point moves away from under this hinge
    # hypothesis (plans.primitives.ring_side), and only where that motion is not mostly
    # along the blade (push_ratio): elsewhere the ring would slide, not turn the leaf
    st = ctx.settings
    min_ratio = st.min_push_ratio
    out = []
    for side in ("below", "above"):
        pset = placement_set(leaf_world, side, offsets=st.offsets, tilts_deg=st.tilts_deg)
        grid = [p for p in pset
                if ring_side(leaf_world, kind, p.offset, p.across) == side
                and push_ratio(leaf_world, p.offset, p.across) >= min_ratio]
        if not grid:
            continue
        key = (leaf_world.leaf_id, round(theta, 6), side)
        if key not in ctx.ranked:
            touch = target_contacts(ctx.planning.scene, leaf_world)
            ctx.ranked[key] = rank_placements(ctx.planning, leaf_world, pset, touch)
        ok = set(grid)
        out += [r for r in ctx.ranked[key] if r.placement in ok]
    out.sort(key=lambda r: (r.support <= 0, -r.score))
    return [r.placement for r in out]


def manipulation_for(c: Candidate, leaf_world: LeafModel, placement: ToolPlacement):
    """The manipulation that turns the leaf by β with the ring at this placement."""
    if c.path == "line":
        return Manipulation(c.kind, paper_distance(leaf_world.length), PAPER_PHI, "line")
    r = max(leaf_world.lever(placement.offset), 1e-3)
    d = 2.0 * r * np.sin(abs(c.beta) / 2.0)
    return Manipulation(c.kind, d, abs(c.beta) * c.phi_factor, "arc")


def st_min_predicted(ctx: InspectionContext) -> float:
    return float(ctx.settings.min_predicted)


def choose(ctx: InspectionContext, leaf_id: int, mode: str = "auto", *,
           exclude=frozenset(), min_beta: float = 0.0, prefer: dict | None = None,
           hinge: int = 0, avoid=frozenset()) -> InspectionChoice | Skip:
    """Best predicted candidate that plans collision-free, or Skip(reason).  ``hinge``: the
    hinge hypothesis to plan under (a retry moves on when the leaf did not turn as predicted);
    ``avoid``: (round(θ, 6), ToolPlacement) pairs not to use again (the leaf slipped off)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        leaf = leaf_model(ctx.twin, leaf_id)
        if hinge >= max(len(leaf.hinges), 1):
            return Skip(int(leaf_id), "no hinge hypothesis left to try")
        leaf = leaf.with_hinge(hinge)
        ranked = candidates(ctx, leaf, mode, exclude, min_beta, hinge)
    except PlantModelError as e:
        return Skip(int(leaf_id), f"leaf model: {e}")
    if not ranked:
        return Skip(int(leaf_id), "no candidate left to try", {"excluded": len(exclude)})
    if mode != "paper":  # paper: blind
        if ranked[0][0].predicted < st_min_predicted(ctx):
            return Skip(int(leaf_id), "no motion is predicted to show the hidden side",
                        {"best_predicted": ranked[0][0].predicted, "candidates": len(ranked)})
        # nor is any other candidate predicted to show nothing (a retry would spend a motion
        # on it once the better ones are tried)
        ranked = [cp for cp in ranked if cp[0].predicted >= st_min_predicted(ctx)]
    st, pctx = ctx.settings, ctx.planning
    dead_angles: set = set()
    no_path: dict = {}  # θ → transits not found there
    good: dict = dict(prefer or {})  # θ → placement that planned before (tried first)
    errors: Counter = Counter()
    examples: dict = {}
    planned = 0
    for c, pred in ranked:
        # CPU seconds: on a shared machine a wall-clock budget makes the choice load-dependent
        if time.process_time() - c0 > st.time_budget_s or planned >= st.candidates_planned:
            errors["planning budget spent"] += 1
            break
        th = round(c.theta, 6)
        if th in dead_angles:
            continue
        T = ctx.set_angle(c.theta)
        lw = leaf.transformed(T)
        places = placements_for(ctx, lw, mode, c.kind, c.theta)
        cache = ctx.reach_caches.setdefault((int(leaf_id), th), ReachCache())
        pl0 = good.get(th)  # planned before at this θ; first only where it suits this kind:
        if pl0 is not None and pl0 in places:  # a push's ring above the blade cannot lift it
            places = [pl0] + [p for p in places if p != pl0]
        if avoid:
            places = [p for p in places if (th, p) not in avoid]
        if c.path == "arc":  # the ring this near the (estimated) hinge: it would barely turn
            places = [p for p in places if lw.lever(p.offset) >= MIN_LEVER * lw.length]
        if not places:
            errors["no free tool pose"] += 1
            dead_angles.add(th)
            continue
        # the ring's sweep for this β (no IK): placements whose press the tool alone could
        # not make cost nothing more, and do not count against the budget
        free = []
        toward = lw.centre - pctx.shoulder()
        toward[2] = 0.0
        touch = target_contacts(pctx.scene, lw)
        for pl in places[:st.sweep_checks]:
            if len(free) >= st.max_placements:
                break
            if pl in cache.failed:
                continue
            m = manipulation_for(c, lw, pl)
            try:
                press_tool_check(pctx, contact_pose(lw, pl, toward), m, lw, pl.offset, touch)
            except PlanningError as e:
                errors["ring sweep blocked"] += 1
                examples.setdefault("ring sweep blocked", str(e)[:200])
                continue
            free.append((pl, m))
        if not free:
            continue
        planned += 1
        plan = None
        no_path_before = errors["NoPathError"]
        for pl, m in free:
            try:
                plan, pl_used = plan_primitives(pctx, lw, [pl], m, ctx.q_park, ctx.q_park,
                                                meta={"mode": mode, "theta_rad": c.theta},
                                                cache=cache)
                break
            except PlanningError as e:
                name = type(e).__name__
                errors[name] += 1
                examples.setdefault(name, str(e)[:200])
        if plan is None:
            no_path[th] = no_path.get(th, 0) + errors["NoPathError"] - no_path_before
            if all(p in cache.failed for p in places) or no_path[th] >= 3:
                dead_angles.add(th)  # nothing left that reaches at this θ (or no transit)
            continue
        good[round(c.theta, 6)] = pl_used
        params = InspectionParams(c.theta, pl_used, m, c.beta)
        notes = [f"planned {planned} candidate(s) in {time.perf_counter() - t0:.1f} s"]
        return InspectionChoice(int(leaf_id), mode, params, plan, c.side, c.predicted, pred,
                                notes, c, good)
    reason = ("no collision-free plan: " + ", ".join(f"{k} ×{v}" for k, v in errors.items())
              if errors else "no candidate planned")
    return Skip(int(leaf_id), reason, {"errors": dict(errors), "examples": examples,
                                       "candidates": len(ranked),
                                       "seconds": round(time.perf_counter() - t0, 2)})
