"""What the inspection camera could see of each bench leaf's hidden side with no tool in the
way: the leaf turned about its true hinge (neighbours at rest) by every β below its break
angle, at every plate angle — an upper bound for `bench inspection`, read from truth only.

The leaves, plant poses and seeds are `bench inspection`'s (same presets, same first
``max_leaves`` twin leaves longer than 5 cm).  Per plate angle the hidden side is the one the
camera sees less of at rest (the policy's rule, with the true leaf), turned toward the
camera: lifted for the underside, pushed for the top.  Set against `bench inspection`'s rows
it splits a shortfall in two: the turn (the leaf did not turn far enough, or slipped) and what
the tool held in front of the leaf hides.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from plans.collision_world import CollisionWorld
from plans.errors import PlanningError
from plans.inspection_policy import PolicySettings
from plans.kinematics import IKSolver
from plans.robot_model import RobotModel
from plans.site import load_inspection_site
from sim.bench import format_table, write_json
from sim.bench.inspection import bench_leaves, preset_seed, setup_preset
from sim.contacts import segment_point_distances
from sim.coverage_truth import true_coverage
from sim.plants.presets import preset_names
from sim.robot_site import HeldTool

SIDES = ("underside", "top")
BREAK_MARGIN = np.radians(3.0)  # the turns tried stay this far below the leaf's break angle
LEVEL = 0.75  # the "hidden side observed at ≥ 75 % coverage"


def leaf_bound(world, camera, leaf_id: int, thetas, betas, site: str = "inspection") -> dict:
    """Per plate angle θ: the hidden side at rest, and its true coverage with the leaf turned
    by each β (NaN at and past the break angle less BREAK_MARGIN).  The plate and the leaf are
    put back where they were."""
    mech = world.mechanics
    brk = float(world.plant.leaf(leaf_id).break_angle)
    angle0 = world.sites[site].angle
    grid, sides = [], []
    try:
        for th in thetas:
            world.set_turntable_angle(site, th)
            mech.reset()
            rest = {s: true_coverage(world, camera, leaf_id, s) for s in SIDES}
            side = min(SIDES, key=lambda s: rest[s])
            sign = 1.0 if side == "underside" else -1.0
            row = []
            for b in betas:
                if b > brk - BREAK_MARGIN:
                    row.append(float("nan"))
                    continue
                mech.bend(leaf_id, sign * b)
                row.append(true_coverage(world, camera, leaf_id, side))
            grid.append(row)
            sides.append(side)
    finally:
        mech.reset()
        world.set_turntable_angle(site, angle0)
    g = np.asarray(grid, float)
    return {"break_deg": float(np.degrees(brk)), "thetas_deg": np.degrees(thetas).tolist(),
            "betas_deg": np.degrees(betas).tolist(), "sides": sides, "coverage": g.tolist(),
            "best": float(np.nanmax(g)) if np.isfinite(g).any() else 0.0}


def _vertex_normal(mesh, i: int) -> np.ndarray:
    """Unit area-weighted normal of the faces round vertex ``i``."""
    f = mesh.faces[np.any(mesh.faces == i, axis=1)]
    V = mesh.vertices
    n = np.cross(V[f[:, 1]] - V[f[:, 0]], V[f[:, 2]] - V[f[:, 0]]).sum(0)
    return n / max(np.linalg.norm(n), 1e-18)


def _blade_now(world, leaf_id: int):
    """The blade's mesh as the mechanics has turned it (plant frame)."""
    return next(c for c in world.plant_components() if c.id == leaf_id).mesh


def ring_on_blade(world, leaf_id: int, side: str, offset: float, heading: float,
                  across: float = 0.0, hold: bool = True, blade=None) -> np.ndarray | None:
    """World TCP pose of a ring resting on the true blade as it is now (turned or not) from
    the tool's side (under it for the underside, over it for the top), ``offset`` × length
    along its principal axis from the centroid (and ``across`` × width sideways), parallel
    to its mean plane, the tube touching the blade's highest point under it; the handle runs
    back along −x, ``heading`` rad from the axis about the normal.  None where the tube
    crosses no part of the blade, or (``hold``) where the simulator's slip rules say the
    ring would not hold it there: borne by its tip or one side edge only, or the blade at
    the first touch steeper than the slip angle to the ring.  ``blade``: the blade's mesh as
    it is now (plant frame), if the caller has it."""
    mech, lt = world.mechanics, world.plant.leaf(leaf_id)
    T = mech.leaf_transform(leaf_id)  # plant frame
    R = T[:3, :3]
    c = R @ lt.centroid + T[:3, 3]
    n, u = R @ lt.normal, R @ lt.principal_axis
    u = u - (u @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    mesh = blade if blade is not None else _blade_now(world, leaf_id)
    s = -1.0 if side == "underside" else 1.0
    p = c + offset * lt.length * u + across * lt.width * v
    rel = mesh.vertices - p
    h = s * (rel @ n)
    r = np.linalg.norm(rel - np.outer(rel @ n, n), axis=1)
    prm = mech.params
    rc = prm.ring_radius + prm.tube_radius
    under = np.abs(r - rc) <= prm.tube_radius
    if not under.any():
        return None
    top = float(h[under].max())
    if hold:  # the mechanics' slip rules: borne by more than the tip or one side edge, and
        # the blade at the first touch within the slip angle of the ring's plane
        sup = mesh.vertices[under & (h >= top - prm.support_tol)]
        if mech.held_by_edge_only(leaf_id, sup):
            return None
        i = np.nonzero(under)[0][np.argmax(h[under])]
        nv = _vertex_normal(mesh, i)
        if np.arccos(min(1.0, abs(float(nv @ n)))) > prm.slip_angle:
            return None
    o = p + s * n * (top + prm.tube_radius + 5e-4)
    x = np.cos(heading) * u + np.sin(heading) * v
    Tp = np.eye(4)
    Tp[:3, :3] = np.column_stack([x, np.cross(n, x), n])
    Tp[:3, 3] = o
    return world.T_world_plant() @ Tp


def _mesh_points(mesh) -> np.ndarray:
    """A mesh's vertices and face centres: the points a contact test samples it by."""
    return np.concatenate([mesh.vertices, mesh.vertices[mesh.faces].mean(axis=1)])


def plant_points_but(world, leaf_id: int) -> np.ndarray:
    """Plant-frame points (vertices and face centres) of everything but leaf ``leaf_id`` and
    its petiole, as they are now: what the held tool must not touch (the bench counts any
    contact but the target leaf's as foreign)."""
    skip = {leaf_id, world.plant.leaf(leaf_id).petiole_id}
    out = [_mesh_points(c.mesh) for c in world.plant_components() if c.id not in skip]
    return np.concatenate(out) if out else np.zeros((0, 3))


def tool_touches(tool, T_plant_tcp: np.ndarray, points: np.ndarray,
                 margin: float = 1e-3) -> bool:
    """Whether any capsule of ``tool`` (a HeldTool) at ``T_plant_tcp`` comes within
    ``margin`` of ``points`` (same frame)."""
    R, t = T_plant_tcp[:3, :3], T_plant_tcp[:3, 3]
    for a, b, r in tool.capsules():
        a, b = R @ a + t, R @ b + t
        lo, hi = np.minimum(a, b) - r - margin, np.maximum(a, b) + r + margin
        P = points[np.all((points >= lo) & (points <= hi), axis=1)]
        if len(P) and (segment_point_distances(a, b, P) < r + margin).any():
            return True
    return False


def held_tool_bound(world, camera, leaf_id: int, bound: dict, tool, *, cells: int = 8,
                    offsets=(-0.2, -0.1, 0.0, 0.1, 0.2, 0.3), headings: int = 8,
                    samples: int = 0, seed: int = 0, level: float = LEVEL,
                    reach=None, reach_tries: int = 40, site: str = "inspection") -> dict:
    """The best true coverage of the hidden side with the ring tool (``tool``: a
    sim.robot_site.HeldTool, the arm not drawn) resting on the turned blade, over ring places
    (``offsets`` × length along the axis, ``headings`` handle directions), at the ``cells``
    plate angle × turn pairs where ``bound`` (:func:`leaf_bound`) shows the most with no tool
    — the tool only hides, so only pairs at ≥ ``level`` without it can reach it with it —
    then, if none reached it, ``samples`` random ones (one of the best 3 × ``cells`` pairs,
    offset −0.4…0.5, across ±0.3 of the width, any heading).  Stops at the first that
    reaches ``level``.  Optimistic: no arm, no motion to get there (the blade is put at the
    turn, its neighbours at rest), every handle direction; but the ring must hold the blade
    where it rests (:func:`ring_on_blade`) and the tool touch nothing else of the plant.

    ``reach(T_world_tcp, plant_points_world) -> bool`` (:class:`ArmReach`): a pose counts only
    where the arm can take it too; asked only of poses that would raise the best, at most
    ``reach_tries`` times per leaf (IK is the slow part)."""
    g = np.nan_to_num(np.asarray(bound["coverage"], float), nan=-1.0)
    th = np.radians(bound["thetas_deg"])
    be = np.radians(bound["betas_deg"])
    order = [ij for ij in zip(*np.unravel_index(np.argsort(-g, axis=None), g.shape), strict=True)
             if g[ij] >= level][:3 * cells]
    grid = [(i, j, f, 0.0, 2 * np.pi * k / headings)
            for i, j in order[:cells] for f in offsets for k in range(headings)]
    rng = np.random.default_rng([seed, leaf_id])
    extra = [(*order[rng.integers(len(order))], rng.uniform(-0.4, 0.5), rng.uniform(-0.3, 0.3),
              rng.uniform(0, 2 * np.pi)) for _ in range(samples if order else 0)]
    mech, angle0 = world.mechanics, world.sites[site].angle
    best = {"coverage": 0.0}
    tried, asked, at = 0, 0, None
    try:
        for i, j, f, a, hd in grid + extra:
            side = bound["sides"][i]
            if at != (i, j):
                world.set_turntable_angle(site, th[i])
                mech.reset()
                mech.bend(leaf_id, (1.0 if side == "underside" else -1.0) * be[j])
                at = (i, j)
                others = plant_points_but(world, leaf_id)
                blade = _blade_now(world, leaf_id)
                blade_pts = _mesh_points(blade)
                T_wp = world.T_world_plant()
                T_pw = np.linalg.inv(T_wp)
                if reach is not None:  # the arm keeps off all of it, the held blade too
                    plant_w = np.concatenate([others, blade_pts]) @ T_wp[:3, :3].T + T_wp[:3, 3]
            T = ring_on_blade(world, leaf_id, side, f, hd, a, blade=blade)
            if T is None:
                continue
            T_pt = T_pw @ T  # nor through the blade it holds
            if tool_touches(tool, T_pt, others) or tool_touches(tool, T_pt, blade_pts, 0.0):
                continue
            tool.T_world_tcp = T
            cov = true_coverage(world, camera, leaf_id, side)
            tried += 1
            if cov <= best["coverage"]:
                continue
            if reach is not None:  # asked only of poses that would raise the best
                if asked >= reach_tries:
                    continue
                asked += 1
                if not reach(T, plant_w):
                    continue
            best = {"coverage": float(cov), "theta_deg": float(np.degrees(th[i])),
                    "beta_deg": float(np.degrees(be[j])), "offset": float(f),
                    "across": float(a), "heading_deg": float(np.degrees(hd)),
                    "without_tool": float(g[i, j])}
            if cov >= level:
                break
    finally:
        tool.T_world_tcp = None
        mech.reset()
        world.set_turntable_angle(site, angle0)
    return {**best, "poses_tried": tried, "cells": min(len(order), cells),
            **({} if reach is None else {"reach_asked": asked})}


class ArmReach:
    """Whether the arm can hold the tool at a pose: the planner's IK (plans.kinematics) finds
    joints within the limits, free of the site's obstacles and self-collision
    (plans.collision_world), with the arm's links (the tool's excepted) ``clearance`` off the
    plant.  For the held-tool bound only (evaluation)."""

    def __init__(self, station_cfg: dict, arm, tool_links, *, clearance: float = 0.005,
                 restarts: int = 60, seed: int = 0):
        site = load_inspection_site(station_cfg)
        robot = RobotModel(T_world_base=site.T_world_base)
        self.world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                                    self_clearance=site.self_clearance,
                                    workspace=site.workspace)
        self.ik = IKSolver(robot, restarts=restarts, seed=seed)
        self.arm, self.tool_links, self.clearance = arm, tuple(tool_links), clearance

    def __call__(self, T_world_tcp: np.ndarray, plant_world: np.ndarray) -> bool:
        def free(q) -> bool:
            if not self.world.is_valid(q):
                return False
            return not any((segment_point_distances(a, b, plant_world) < r + self.clearance).any()
                           for link, a, b, r in self.arm.link_capsules(q)
                           if link not in self.tool_links)
        try:
            self.ik.solve(T_world_tcp, accept=free)
        except PlanningError:
            return False
        return True


def _first_beta(g: np.ndarray, betas_deg: np.ndarray, level: float) -> float | None:
    """The smallest turn (any plate angle) at which the coverage reaches ``level``."""
    reach = np.nan_to_num(g, nan=-1.0) >= level
    cols = np.nonzero(reach.any(axis=0))[0]
    return float(betas_deg[cols[0]]) if len(cols) else None


def run(station_cfg: dict, *, presets=None, seed: int = 0, max_leaves: int | None = 3,
        n_angles: int = 24, beta_step_deg: float = 5.0,
        max_beta_deg: float = PolicySettings().max_beta_deg, with_tool: bool = False,
        tool_samples: int = 400, with_arm: bool = False,
        json_path: Path | None = None) -> dict:
    presets = list(presets or preset_names())
    thetas = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    betas_deg = np.arange(0.0, 90.0 + 1e-9, beta_step_deg)
    betas = np.radians(betas_deg)
    level = LEVEL
    rows = []
    t0 = time.perf_counter()
    for i, preset in enumerate(presets):
        st, twin, true_of, _, _ = setup_preset(station_cfg, preset,
                                               preset_seed(seed, preset, i), (0.0, 0.0))
        with st:
            tool = None
            if with_tool:  # the ring and handle alone, wherever they rest; the arm not drawn
                arm_views = st.world.scene_sources("inspection")
                for src in arm_views:
                    st.world.remove_scene_source("inspection", src)
                tool = HeldTool(st.arm, st.tool.links)
                st.world.add_scene_source("inspection", tool)
            reach = ArmReach(station_cfg, st.arm, st.tool.links, seed=seed) if with_arm else None
            for lid in bench_leaves(st, twin, true_of, max_leaves):
                tid = true_of[lid]
                b = leaf_bound(st.world, st.inspection_camera, tid, thetas, betas)
                g = np.asarray(b["coverage"], float)
                upto = g[:, betas_deg <= max_beta_deg + 1e-9]
                b.update(preset=preset, leaf=lid, true_leaf=tid,
                         best_within_max_beta=float(np.nanmax(upto)),
                         first_beta_to_level=_first_beta(g, betas_deg, level))
                msg = ""
                if tool is not None:
                    lim = dict(b, coverage=np.where(betas_deg <= max_beta_deg + 1e-9, g,
                                                    np.nan).tolist())
                    b["with_tool"] = held_tool_bound(st.world, st.inspection_camera, tid, lim,
                                                     tool, samples=tool_samples, seed=seed,
                                                     level=level, reach=reach)
                    msg = f"; with the tool {b['with_tool']['coverage']:.2f}"
                rows.append(b)
                print(f"  {preset} leaf {lid} (true {tid}): best {b['best']:.2f}, "
                      f"≤ {max_beta_deg:.0f}° {b['best_within_max_beta']:.2f}, ≥ {level:.2f} "
                      f"from β {b['first_beta_to_level']}° (breaks at {b['break_deg']:.0f}°)"
                      + msg, flush=True)
    reach = [r for r in rows if r["best_within_max_beta"] >= level]
    fb = [r["first_beta_to_level"] for r in reach if r["first_beta_to_level"] is not None]
    fig = {"leaves": len(rows), "reach_level": len(reach),
           "reach_rate": len(reach) / max(len(rows), 1), "level": level,
           "median_first_beta_deg": float(np.median(fb)) if fb else None,
           "rows": rows, "seconds": time.perf_counter() - t0}
    table = [(f"ALL ({len(rows)} leaves)",
              f"hidden side ≥ {level:.2f} reachable with no tool, below the break "
              f"angle and ≤ {max_beta_deg:.0f}°: {len(reach)}/{len(rows)}; "
              f"median smallest turn {fig['median_first_beta_deg']}°")]
    if with_tool:
        held = [r for r in rows if r["with_tool"]["coverage"] >= level]
        fig.update(reach_level_with_tool=len(held),
                   reach_rate_with_tool=len(held) / max(len(rows), 1))
        table.append(("with the ring tool", f"≥ {level:.2f} with the ring and handle resting "
                                            f"on the blade where it holds, touching nothing "
                                            + ("else, the arm able to take it: "
                                               if with_arm else "else (no arm, any heading): ")
                                            + f"{len(held)}/{len(rows)}"))
    print(format_table(table, "inspection bound: the leaf turned about its true hinge"))
    settings = {"presets": presets, "seed": seed, "max_leaves": max_leaves,
                "n_angles": n_angles, "beta_step_deg": beta_step_deg,
                "max_beta_deg": max_beta_deg, "break_margin_deg": float(np.degrees(BREAK_MARGIN)),
                "with_tool": with_tool, "tool_samples": tool_samples if with_tool else 0,
                "with_arm": bool(with_tool and with_arm)}
    return write_json(json_path, "inspection_bound", settings, fig)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("inspection-bound", help="what each inspection-bench leaf's hidden "
                                                     "side shows turned with no tool (truth)")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--presets", nargs="+", default=None)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--max-leaves", type=int, default=3, help="per preset (the bench's default "
                                                            "quick run: 3)")
    b.add_argument("--angles", type=int, default=24, help="plate angles over the full turn")
    b.add_argument("--with-tool", action="store_true",
                   help="also the best coverage with the ring tool resting on the turned blade")
    b.add_argument("--tool-samples", type=int, default=400,
                   help="random tool poses per leaf after the grid (with --with-tool)")
    b.add_argument("--with-arm", action="store_true",
                   help="with --with-tool: only tool poses the arm can take (IK, collision-free)")
    b.set_defaults(func=lambda a: (run(load_station_cfg(a.station), presets=a.presets,
                                       seed=a.seed, max_leaves=a.max_leaves,
                                       n_angles=a.angles, with_tool=a.with_tool,
                                       tool_samples=a.tool_samples, with_arm=a.with_arm,
                                       json_path=a.json), 0)[1])
