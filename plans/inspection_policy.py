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
from plans.geometry import segment_distances
from plans.kinematics import IKSolver
from plans.leaf_rest import RestingContact, resting_contact
from plans.plan_file import Plan
from plans.planner import JointPlanner, PlannerSettings, reseed_ompl
from plans.primitives import (
    SIDES,
    LeafModel,
    Manipulation,
    PlanningContext,
    RankedPlacement,
    ReachCache,
    ToolPlacement,
    alignment_angle,
    alignment_angles,
    contact_pose,
    hidden_side,
    leaf_model,
    offset_pose,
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
    max_beta_deg: float = 55.0  # below most of the sim's break angles (presets 60–80° ± 5°)
    #   but NOT croton's (40° ± 5°: 35.5–44.1° on its preset seed) nor the lowest chroma-belize
    #   leaves (55.5°): a 45° press breaks a croton leaf (bench: croton leaf 8, three pushes to
    #   −56°).  The twin cannot tell a brittle leaf: the recipe's max_leaf_turn_deg sets this
    #   for the species on the station (the bench keeps the default)
    max_placements: int = 8  # placements planned (past the cheap tool check) per candidate
    sweep_checks: int = 300  # best-ranked placements whose ring sweep is checked per candidate
    # Clearance of the arm at the target (slide in, press, release, retreat) vs the site's 10 mm
    # in transit: the twin's surfaces are within ~4 mm of the true ones on sampled twins and
    # the plant's registration adds ~2 mm (independent: √(4² + 2²) ≈ 4.5 mm); 5 mm keeps the
    # arm and the ring off the neighbours and stems under that error, while the ring itself
    # may touch the target blade (and its petiole).  10 mm everywhere left most leaves of a
    # rosette without a plan.
    near_clearance: float = 0.005
    time_budget_s: float = 60.0  # CPU seconds of planning per leaf, all candidates: a cap
    #   for a slow machine (the longest of 14 choices on pp-philodendron + anthurium × 3
    #   leaves took 34 CPU s); the counts below are what bound a choice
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
    # the held tool in the inspection image: the ring and its handle lie between the camera
    # and a revealed hidden side and hid 30–60 % of it at the ranking's first poses (bench,
    # the tool drawn).  Each ring pose's predicted coverage with the tool at the press's end
    # (:class:`ToolView`) joins its ranking score with this weight (score units per unit of
    # coverage; rank_placements' tipward and tilt penalties are sized against it); 0: off
    view_weight: float = 4.0
    # candidates (θ, β, φ) priced with the tool before the best of them is planned: the tool
    # only ever hides more, so a candidate whose prediction without it is below the best
    # priced one is not priced
    view_candidates: int = 4
    view_samples: int = 1500  # hidden-side samples the tool's rays are tested against
    # the leaf turns further than planned: on the eight-preset bench (801385d, 27 motions that
    # moved the leaf) the true turn was 0.85–1.78 × β, median 1.12, upper quartile 1.25 (the
    # twin's hinge and lever are not the true ones, and the ring binds where its tube meets
    # the blade, not at its centre).  A leaf turned past β slides behind the held ring: at
    # 1.33 × β the ring hid 47 % of pepper-1 leaf 5's hidden side where the twin at β said 5 %.
    # Each ring pose is priced with the tool at the turn β and at ``overshoot`` × β: the mean
    # of the two coverages with the tool held there, the one at overshoot × β counted at most
    # as high as at β (held_coverage); 1: priced at β only
    overshoot: float = 1.25
    # … and where the twin tells it, the leaf's turn is where it comes to rest against the
    # held tool (plans.leaf_rest): each ring pose is priced with the leaf turned to there
    # (``overshoot`` then only where that is unknown), and a pose that would turn the leaf
    # past ``max_beta_deg`` is not planned.  ``rest_step_deg``: the turns priced are rounded
    # to this (each distinct one costs a prediction)
    rest_turn: bool = True
    rest_step_deg: float = 2.5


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
    rest_turn: float | None = None  # rad: the leaf's turn resting on the held tool (predicted)
    motion_key: tuple | None = None  # made_key of the planned motion


@dataclass
class Skip:
    leaf_id: int
    reason: str
    details: dict = field(default_factory=dict)


class ToolView:
    """The hidden side of the moved leaf as the inspection camera would see it, for pricing
    where the tool is held: the share of it whose line of sight to the camera passes through
    the ring or its handle at a TCP pose.

    Why not ``predict(tool_parts_W=…)`` per pose: every call builds the whole twin's ray
    scene (0.12–0.19 s) while only the tool moves between the ring poses of one (θ, β); here
    the leaf is sampled once and each pose costs a segment–capsule distance test (3–6 ms).
    The tool's share is taken of the samples that face the camera, ignoring other occluders,
    so coverage with the tool ≈ coverage without × (1 − share): on pp-philodendron (51 ring
    poses of 2 leaves) within 0.019 on average (0.041 at most) of ``predict_coverage`` with
    the tool at the press's end."""

    def __init__(self, twin, leaf_id: int, motion, T_cam_plant, side: str,
                 max_samples: int = 1500):
        from drivers.ring_tool import load_ring_tool_config
        from plans.coverage import leaf_mesh, sample_surface

        comp = twin.component(int(leaf_id))
        if comp.normal is None:
            raise PlantModelError(f"twin leaf {leaf_id} has no normal: its hidden side is "
                                  f"unknown")
        V, F = leaf_mesh(comp)
        T = np.eye(4) if motion is None else np.asarray(motion.transform(), float)
        V = V @ T[:3, :3].T + T[:3, 3]
        tri = V[F]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(n, axis=1)
        n /= np.maximum(2.0 * area[:, None], 1e-18)
        n = np.where((n @ (T[:3, :3] @ np.asarray(comp.normal, float)))[:, None] < 0, -n, n)
        spacing = max(1.5e-3, float(np.sqrt(area.sum() / max_samples)))
        P, fid, w = sample_surface(V, F, spacing)
        self.camera = np.linalg.inv(np.asarray(T_cam_plant, float))[:3, 3]  # in W
        d = np.einsum("ij,ij->i", n[fid], self.camera - P)
        idx = np.nonzero(d < 0 if side == "underside" else d > 0)[0]
        if len(idx) > max_samples:  # evenly thinned (the share is a ratio of their weights)
            idx = idx[np.linspace(0, len(idx) - 1, max_samples).astype(int)]
        self.points, self.weights = P[idx], w[idx]
        self._tool_cfg = load_ring_tool_config()

    def hidden_share(self, T_plant_tcp: np.ndarray) -> float:
        """Share (0–1) of the hidden side facing the camera that the tool at ``T_plant_tcp``
        (TCP pose in W) hides."""
        from plans.coverage import ring_tool_parts

        if not len(self.points) or self.weights.sum() <= 0:
            return 0.0
        parts = ring_tool_parts(T_plant_tcp, self._tool_cfg)
        A = np.array([p[1] for p in parts])
        B = np.array([p[2] for p in parts])
        r = np.array([p[3] for p in parts])
        hid = (segment_distances(self.camera, self.points[:, None], A[None], B[None])
               < r).any(1)
        return float(self.weights[hid].sum() / self.weights.sum())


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
    # counted budgets, so a choice does not depend on the machine's load: on the bench
    # (pp-philodendron + anthurium × 3 leaves, 8 transits through OMPL) a solve took 27
    # iterations at the median and 371 at most (1.8 s: one step from the old 2 s wall-clock
    # limit), and the 50 ms of random shortcuts were 2–13 tries
    planner_settings: PlannerSettings = field(default_factory=lambda: PlannerSettings(
        time_limit=20.0, max_iterations=600, shortcut_tries=10))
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
        self.ranked: dict = {}  # (leaf id, θ, side [, kind, hinge]) → ranked placements
        self.views: dict = {}  # (leaf id, θ, β, hinge point) → ToolView
        self.overshot: dict = {}  # (leaf id, θ, β, hinge point) → coverage predicted there
        self.at_turn: dict = {}  # (leaf id, θ, turn, hinge point) → coverage predicted there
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

    def reseed(self, *key: int) -> None:
        """Restart the planning's random streams (the IK's restarts, OMPL's samplers) from
        ``(seed, *key)``: a leaf's plans then depend on the leaf and the plant, not on how
        many samples the leaves planned before it drew (a change to one leaf's planning moved
        every later leaf's on the bench)."""
        ss = np.random.SeedSequence([int(self.seed), *(int(k) for k in key)])
        self.planning.ik.rng = np.random.default_rng(ss)
        if self.planner_settings.seed is not None:
            reseed_ompl(int(ss.generate_state(1)[0] % 2**31))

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
    return [r.placement for r in ranked_placements_for(ctx, leaf_world, kind, theta)]


def ranked_placements_for(ctx: InspectionContext, leaf_world: LeafModel, kind: str,
                          theta: float) -> list[RankedPlacement]:
    """:func:`placements_for` (ours) with their ranking scores."""
    # the ring comes from the side its blade point moves away from under this hinge
    # hypothesis (plans.primitives.ring_side), and only where that motion is not mostly
    # along the blade (push_ratio): elsewhere the ring would slide, not turn the leaf
    st = ctx.settings
    # per leaf, θ, primitive and hinge (the side rule depends on it): a choice asks again for
    # every candidate at the same θ
    key = (leaf_world.leaf_id, round(theta, 6), kind, tuple(np.round(leaf_world.hinge, 6)))
    if key in ctx.ranked:
        return ctx.ranked[key]
    min_ratio = st.min_push_ratio
    out = []
    for side in ("below", "above"):
        pset = placement_set(leaf_world, side, offsets=st.offsets, tilts_deg=st.tilts_deg)
        grid = [p for p in pset
                if ring_side(leaf_world, kind, p.offset, p.across) == side
                and push_ratio(leaf_world, p.offset, p.across) >= min_ratio]
        if not grid:
            continue
        rkey = (leaf_world.leaf_id, round(theta, 6), side)
        if rkey not in ctx.ranked:
            touch = target_contacts(ctx.planning.scene, leaf_world)
            ctx.ranked[rkey] = rank_placements(ctx.planning, leaf_world, pset, touch)
        ok = set(grid)
        out += [r for r in ctx.ranked[rkey] if r.placement in ok]
    out.sort(key=lambda r: (r.support <= 0, -r.score))
    ctx.ranked[key] = out
    return out


def manipulation_for(c: Candidate, leaf_world: LeafModel, placement: ToolPlacement):
    """The manipulation that turns the leaf by β with the ring at this placement."""
    if c.path == "line":
        return Manipulation(c.kind, paper_distance(leaf_world.length), PAPER_PHI, "line")
    r = max(leaf_world.lever(placement.offset), 1e-3)
    d = 2.0 * r * np.sin(abs(c.beta) / 2.0)
    return Manipulation(c.kind, d, abs(c.beta) * c.phi_factor, "arc")


@dataclass
class _Priced:
    """One candidate's ring poses ready to plan: (placement, manipulation, predicted coverage
    with the tool held there), best first."""

    idx: int  # rank by the prediction without the tool (ties: the earlier)
    c: Candidate
    pred: object
    lw: LeafModel
    cache: ReachCache
    free: list
    places: list  # every placement at its θ (all failed: nothing reaches there)
    objective: tuple = ()  # (held, score + view_weight × coverage) of its first pose

    @property
    def value(self) -> float:
        return float(self.free[0][2])


def _hinge_key(leaf: LeafModel) -> tuple:
    """The predictions' cache key for the hinge they turn the leaf about: its place, not its
    index (a hinge fitted to an attempt's image takes the next index whatever its place)."""
    return tuple(np.round(np.asarray(leaf.hinge, float), 6))


def _tool_view(ctx: InspectionContext, leaf: LeafModel, c: Candidate,
               beta: float | None = None) -> ToolView:
    beta = c.beta if beta is None else beta
    key = (leaf.leaf_id, round(c.theta, 6), round(beta, 6), _hinge_key(leaf))
    if key not in ctx.views:
        ctx.views[key] = ToolView(ctx.twin, leaf.leaf_id, motion_for(ctx, leaf, beta),
                                  ctx.T_cam_plant(c.theta), c.side,
                                  ctx.settings.view_samples)
    return ctx.views[key]


def _overshot(ctx: InspectionContext, leaf: LeafModel, c: Candidate):
    """(ToolView, coverage without the tool) with the leaf turned ``overshoot`` × β, or None
    when pricing at β only."""
    f = float(ctx.settings.overshoot)
    if not f > 1.0:
        return None
    beta = f * c.beta
    key = (leaf.leaf_id, round(c.theta, 6), round(beta, 6), _hinge_key(leaf))
    if key not in ctx.overshot:
        ctx.overshot[key] = float(predict(ctx, leaf, c.theta, beta, c.side).coverage)
    return _tool_view(ctx, leaf, c, beta), ctx.overshot[key]


def held_coverage(predicted: float, view: ToolView, over, T_plant_tcp: np.ndarray) -> float:
    """Coverage with the tool held at ``T_plant_tcp`` (W): ``predicted`` (without the tool,
    the leaf turned by β) less the tool's share; with ``over`` (:func:`_overshot`) the mean of
    that and the same with the leaf turned further — never credited above β's, so the
    prediction at β stays the bound the pricing in :func:`choose` relies on."""
    seen = predicted * (1.0 - view.hidden_share(T_plant_tcp))
    if over is None:
        return seen
    view_o, predicted_o = over
    return 0.5 * (seen + min(predicted_o, predicted) * (1.0 - view_o.hidden_share(T_plant_tcp)))


def rest_contact_of(ctx: InspectionContext, leaf: LeafModel, c: Candidate, side: str,
                    T_plant_tcp, T_plant_start, path=(),
                    max_turn: float | None = None) -> RestingContact | None:
    """How the leaf rests against the tool held at ``T_plant_tcp`` (W) on the blade's ``side``
    (the placement's), the tool having come in through ``T_plant_start`` and pressed along
    ``path`` (W poses from the press's start; plans.leaf_rest); None when not modelled
    (settings, a line path).  Its turn is None past ``max_turn`` (rad; default:
    plans.leaf_rest's search)."""
    if not ctx.settings.rest_turn or c.path != "arc":
        return None
    kw = {} if max_turn is None else {"max_turn": max_turn}
    return resting_contact(leaf, T_plant_tcp, c.kind, side=side, T_start=T_plant_start,
                           path=path, **kw)


def held_at_rest(ctx: InspectionContext, leaf: LeafModel, c: Candidate, turn: float,
                 T_plant_tcp: np.ndarray) -> float:
    """Coverage with the tool held at ``T_plant_tcp`` (W) and the leaf resting on it, turned by
    ``turn`` (rounded to ``rest_step_deg``): the prediction there less the tool's share —
    never credited above the candidate's prediction at β without the tool, the bound the
    pricing in :func:`choose` relies on."""
    step = np.radians(ctx.settings.rest_step_deg)
    a = float(np.round(turn / step) * step)
    key = (leaf.leaf_id, round(c.theta, 6), round(a, 6), _hinge_key(leaf))
    if key not in ctx.at_turn:
        ctx.at_turn[key] = float(predict(ctx, leaf, c.theta, a, c.side).coverage)
    seen = ctx.at_turn[key] * (1.0 - _tool_view(ctx, leaf, c, a).hidden_share(T_plant_tcp))
    return min(seen, c.predicted)


def with_fitted_hinge(leaf: LeafModel, point) -> LeafModel:
    """``leaf`` with hinge ``point`` (None: none) as its last hypothesis."""
    if point is None:
        return leaf
    return replace(leaf, hinges=tuple(leaf.hinges) + (np.asarray(point, float),))


def st_min_predicted(ctx: InspectionContext) -> float:
    return float(ctx.settings.min_predicted)


def made_key(theta: float, placement: ToolPlacement, manip: Manipulation,
             hinge: np.ndarray) -> tuple:
    """What makes a motion the same motion: the plate angle, the ring's place on the blade and
    its press (distance, turn, path) about the same hinge point (to the millimetre)."""
    return (round(float(theta), 6), placement, manip.kind, round(float(manip.d), 5),
            round(float(manip.phi), 6), manip.path,
            tuple(np.round(np.asarray(hinge, float) * 1000).astype(int).tolist()))


def choose(ctx: InspectionContext, leaf_id: int, mode: str = "auto", *,
           exclude=frozenset(), min_beta: float = 0.0, prefer: dict | None = None,
           hinge: int = 0, avoid=frozenset(), fitted_hinge=None,
           made=frozenset()) -> InspectionChoice | Skip:
    """Best predicted candidate that plans collision-free, or Skip(reason).  ``hinge``: the
    hinge hypothesis to plan under (a retry moves on when the leaf did not turn as predicted);
    ``fitted_hinge``: a hinge point fitted to an earlier attempt, the last hypothesis
    (:func:`with_fitted_hinge`); ``avoid``: (round(θ, 6), ToolPlacement) pairs not to use
    again (the leaf did not follow; θ None: the leaf slipped off it, and no placement that
    meets the blade where it does is used at any θ); ``made``: motions already made
    (:func:`made_key`), not planned again — the tool would move as it did and the leaf with it
    (bench, croton leaf 102: the same push twice, 0.00 true both times, the second after a
    refitted hinge had made it a new candidate)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        leaf = with_fitted_hinge(leaf_model(ctx.twin, leaf_id), fitted_hinge)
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
    slipped = {pl.on_blade() for th, pl in avoid if th is None}
    no_path: dict = {}  # θ → transits not found there
    good: dict = dict(prefer or {})  # θ → placement that planned before (tried first)
    errors: Counter = Counter()
    examples: dict = {}
    priced = mode != "paper" and st.view_weight > 0  # paper: blind to the tool too

    def evaluate(idx: int, c: Candidate, pred) -> _Priced | None:
        """The candidate's ring poses whose press the tool alone can make (no IK), best
        first, priced with the tool in view; None when there is none."""
        th = round(c.theta, 6)
        if th in dead_angles:
            return None
        T = ctx.set_angle(c.theta)
        lw = leaf.transformed(T)
        if mode == "paper":
            places = [RankedPlacement(p, 0.0, 1.0, 1.0)
                      for p in placements_for(ctx, lw, mode, c.kind, c.theta)]
        else:
            places = ranked_placements_for(ctx, lw, c.kind, c.theta)
        pl0 = good.get(th)  # planned before at this θ; first only where it suits this kind:
        # a push's ring above the blade cannot lift it
        places = [r for r in places if (th, r.placement) not in avoid
                  and r.placement.on_blade() not in slipped]
        if c.path == "arc":  # the ring this near the (estimated) hinge: it would barely turn
            places = [r for r in places if lw.lever(r.placement.offset) >= MIN_LEVER * lw.length]
        if not places:
            errors["no free tool pose"] += 1
            dead_angles.add(th)
            return None
        cache = ctx.reach_caches.setdefault((int(leaf_id), th), ReachCache())
        view = _tool_view(ctx, leaf, c) if priced else None
        over = _overshot(ctx, leaf, c) if priced else None
        T_plant_world = np.linalg.inv(T)
        toward = lw.centre - pctx.shoulder()
        toward[2] = 0.0
        touch = target_contacts(pctx.scene, lw)
        # the ring's sweep for this β: placements whose press the tool alone could not make
        # cost nothing more, and do not count against the budget; the stand-off changes
        # neither the press nor where the tool is held, so each contact is checked once
        swept: dict = {}
        holds: dict = {}  # … and whether the tool holds the leaf where it rests on it
        free = []
        for r in places[:st.sweep_checks]:
            if view is None and len(free) >= st.max_placements and r.placement != pl0:
                continue
            pl = r.placement
            if pl in cache.failed:
                continue
            k = (pl.side, pl.offset, pl.across, pl.tilt, pl.heading, pl.yaw)
            m = manipulation_for(c, lw, pl)
            if made and made_key(c.theta, pl, m, leaf.hinge) in made:
                continue
            if k not in swept:
                try:
                    T_c = contact_pose(lw, pl, toward)
                    poses = press_tool_check(pctx, T_c, m, lw, pl.offset, touch)
                    T_end = T_plant_world @ poses[-1]
                    rc = None if view is None else rest_contact_of(
                        ctx, leaf, c, pl.side, T_end,
                        T_plant_world @ offset_pose(T_c, pl.side, pl.standoff),
                        [T_plant_world @ T for T in [T_c, *poses[:-1]]],
                        np.radians(st.max_beta_deg))
                    turn = None if rc is None else rc.turn
                    holds[k] = True if rc is None else rc.held
                    if rc is not None and turn is None:  # it would rest past the limit
                        errors["leaf would turn past the limit"] += 1
                        examples.setdefault("leaf would turn past the limit",
                                            f"more than {st.max_beta_deg:.0f}° resting on the "
                                            f"tool at offset {pl.offset:.3f} m")
                        swept[k] = None
                    elif view is None:
                        swept[k] = c.predicted
                    elif turn is None:
                        swept[k] = held_coverage(c.predicted, view, over, T_end)
                    else:
                        swept[k] = held_at_rest(ctx, leaf, c, turn, T_end)
                except PlanningError as e:
                    errors["ring sweep blocked"] += 1
                    examples.setdefault("ring sweep blocked", str(e)[:200])
                    swept[k] = None
            if swept[k] is not None:
                free.append((r, m, swept[k], holds.get(k, True)))
        # one objective for the poses of every candidate: the ranking's score (support,
        # clearance, tilt, tipward…) plus the coverage the held tool leaves
        if not free:
            return None
        if view is not None:  # poses that hold the leaf where it rests first (a blade borne
            # by its tip or one edge slips off), then as ranked
            free.sort(key=lambda f: (f[0].support <= 0 or not f[3],
                                     -(f[0].score + st.view_weight * f[2])))
        first = next((f for f in free if f[0].placement == pl0), None)  # (r, m, value, holds)
        if first is not None and first[2] >= free[0][2] - 0.05:  # it planned: try it first
            free = [first] + [f for f in free if f is not first]
        free = free[:st.max_placements]
        r0 = free[0][0]
        return _Priced(idx, c, pred, lw, cache, [(f[0].placement, f[1], f[2]) for f in free],
                       [r.placement for r in places],
                       (r0.support > 0 and free[0][3], r0.score + st.view_weight * free[0][2]))

    pending = list(enumerate(ranked))
    pool: list[_Priced] = []
    planned, n_priced, pricing_s = 0, 0, 0.0
    while True:
        # CPU seconds: on a shared machine a wall-clock budget makes the choice load-dependent
        if time.process_time() - c0 > st.time_budget_s or planned >= st.candidates_planned:
            errors["planning budget spent"] += 1
            break
        pool = [e for e in pool if round(e.c.theta, 6) not in dead_angles]
        # price more candidates while one not priced could still beat the best priced one
        # (the tool only hides: its prediction without the tool bounds its value)
        while pending and (not pool or (priced and len(pool) < st.view_candidates
                                        and pending[0][1][0].predicted
                                        > max(e.value for e in pool) + 0.005)):
            i, (c, pred) = pending.pop(0)
            p0 = time.process_time()
            e = evaluate(i, c, pred)
            pricing_s += time.process_time() - p0
            n_priced += 1
            if e is not None:
                pool.append(e)
        if not pool:
            break
        # the candidate whose first pose is best by the same objective (a tilted-only or
        # tipward-only candidate does not win on coverage alone: those poses slip more)
        best = max(pool, key=lambda e: (e.objective[0], round(e.objective[1], 2), -e.idx))
        pool.remove(best)
        c, pred, lw, cache = best.c, best.pred, best.lw, best.cache
        th = round(c.theta, 6)
        ctx.set_angle(c.theta)  # pricing others moved the plant in the planner's worlds
        planned += 1
        plan = None
        no_path_before = errors["NoPathError"]
        for pl, m, _ in best.free:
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
            if all(p in cache.failed for p in best.places) or no_path[th] >= 3:
                dead_angles.add(th)  # nothing left that reaches at this θ (or no transit)
            continue
        good[th] = pl_used
        params = InspectionParams(c.theta, pl_used, m, c.beta)
        notes = [f"planned {planned} candidate(s) in {time.perf_counter() - t0:.1f} s"]
        if priced:
            seen = next(v for p, _, v in best.free if p == pl_used)
            notes.append(f"predicted {c.predicted:.2f} without the tool, ~{seen:.2f} with it "
                         f"held there; {n_priced} candidate(s) swept and priced in "
                         f"{pricing_s:.1f} CPU s")
        return InspectionChoice(int(leaf_id), mode, params, plan, c.side, c.predicted, pred,
                                notes, c, good,
                                motion_key=made_key(c.theta, pl_used, m, leaf.hinge))
    reason = ("no collision-free plan: " + ", ".join(f"{k} ×{v}" for k, v in errors.items())
              if errors else "no candidate planned")
    return Skip(int(leaf_id), reason, {"errors": dict(errors), "examples": examples,
                                       "candidates": len(ranked),
                                       "seconds": round(time.perf_counter() - t0, 2)})
