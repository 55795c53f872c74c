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

from plans.inspection_policy import PolicySettings
from sim.bench import format_table, write_json
from sim.bench.inspection import bench_leaves, setup_preset
from sim.coverage_truth import true_coverage
from sim.plants.presets import preset_names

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


def _first_beta(g: np.ndarray, betas_deg: np.ndarray, level: float) -> float | None:
    """The smallest turn (any plate angle) at which the coverage reaches ``level``."""
    reach = np.nan_to_num(g, nan=-1.0) >= level
    cols = np.nonzero(reach.any(axis=0))[0]
    return float(betas_deg[cols[0]]) if len(cols) else None


def run(station_cfg: dict, *, presets=None, seed: int = 0, max_leaves: int | None = 3,
        n_angles: int = 24, beta_step_deg: float = 5.0,
        max_beta_deg: float = PolicySettings().max_beta_deg,
        json_path: Path | None = None) -> dict:
    presets = list(presets or preset_names())
    thetas = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    betas_deg = np.arange(0.0, 90.0 + 1e-9, beta_step_deg)
    betas = np.radians(betas_deg)
    level = LEVEL
    rows = []
    t0 = time.perf_counter()
    for i, preset in enumerate(presets):
        st, twin, true_of, _, _ = setup_preset(station_cfg, preset, seed + i, (0.0, 0.0))
        with st:
            for lid in bench_leaves(st, twin, true_of, max_leaves):
                tid = true_of[lid]
                b = leaf_bound(st.world, st.inspection_camera, tid, thetas, betas)
                g = np.asarray(b["coverage"], float)
                upto = g[:, betas_deg <= max_beta_deg + 1e-9]
                b.update(preset=preset, leaf=lid, true_leaf=tid,
                         best_within_max_beta=float(np.nanmax(upto)),
                         first_beta_to_level=_first_beta(g, betas_deg, level))
                rows.append(b)
                print(f"  {preset} leaf {lid} (true {tid}): best {b['best']:.2f}, "
                      f"≤ {max_beta_deg:.0f}° {b['best_within_max_beta']:.2f}, ≥ {level:.2f} "
                      f"from β {b['first_beta_to_level']}° (breaks at {b['break_deg']:.0f}°)",
                      flush=True)
    reach = [r for r in rows if r["best_within_max_beta"] >= level]
    fb = [r["first_beta_to_level"] for r in reach if r["first_beta_to_level"] is not None]
    fig = {"leaves": len(rows), "reach_level": len(reach),
           "reach_rate": len(reach) / max(len(rows), 1), "level": level,
           "median_first_beta_deg": float(np.median(fb)) if fb else None,
           "rows": rows, "seconds": time.perf_counter() - t0}
    print(format_table([(f"ALL ({len(rows)} leaves)",
                         f"hidden side ≥ {level:.2f} reachable with no tool, below the break "
                         f"angle and ≤ {max_beta_deg:.0f}°: {len(reach)}/{len(rows)}; "
                         f"median smallest turn {fig['median_first_beta_deg']}°")],
                       "inspection bound: the leaf turned about its true hinge, no tool"))
    settings = {"presets": presets, "seed": seed, "max_leaves": max_leaves,
                "n_angles": n_angles, "beta_step_deg": beta_step_deg,
                "max_beta_deg": max_beta_deg, "break_margin_deg": float(np.degrees(BREAK_MARGIN))}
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
    b.set_defaults(func=lambda a: (run(load_station_cfg(a.station), presets=a.presets,
                                       seed=a.seed, max_leaves=a.max_leaves,
                                       n_angles=a.angles, json_path=a.json), 0)[1])
