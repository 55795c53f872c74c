"""Planning bench: kinematics, then approach queries below and above leaf centres on the eight
presets, every returned path re-checked against the simulator's TRUE plant meshes.

The planner's obstacle world is built the way the twin would give it: points sampled on the
true plant surfaces (one in every true triangle, so thin tips are covered as splats cover them,
plus one per 4 mm square; leaves → per-leaf surface meshes through those points), stems and
petioles as capsule chains along their centre lines, the pot as a cylinder; the plant frame's
pose is the true one (registration's job, scored elsewhere).  How far each twin leaf mesh is
from its true leaf is reported next to the clearance.

For each leaf the inspection turntable turns the leaf toward the arm (what the inspection
sequence does), then one query per side plans a transit from the parked pose to a stand-off
pose 5 cm below / above the leaf centre.  A query is *feasible* when some goal orientation
(five turns of the ring about the leaf normal) has a collision-free IK solution in the
planner's world; *solved* when a path is returned.  Each returned path is timed (toppra),
checked against the limits the way the arm checks it, and its timed trajectory re-checked at
1 mm spacing of every capsule end against the true meshes (leaves, petioles, stems, pot,
clearance 0).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from drivers.interfaces import JointLimits
from drivers.yumi_joint_order import controller_deg_to_urdf_rad
from plans.approach import approach_goals, leaf_frame, plan_transit_to, timed_and_checked
from plans.collision_world import CollisionWorld, cylinder_obstacle, mesh_obstacle
from plans.errors import GoalInCollisionError, NoPathError, PlanningError, UnreachableError
from plans.kinematics import IKSolver, pose_error
from plans.motion_check import max_tool_spacing, path_collisions
from plans.planner import JointPlanner, PlannerSettings, seed_ompl
from plans.plant_obstacles import (
    LeafSurface,
    PlantObstacles,
    PotCylinder,
    StemTube,
    leaf_surface_mesh,
)
from plans.robot_model import RobotModel
from plans.site import load_inspection_site, rot_z
from plans.timing import limit_violations
from plans.twin_adapter import plant_obstacles_from_twin
from reconstruction.twin.assemble import build_twin
from reconstruction.twin.loading import Cloud
from sim.bench import format_table, write_json
from sim.plants.generator import build_plant
from sim.plants.model import ComponentKind, Mesh
from sim.plants.presets import preset_names
from sim.robot_site import HOME_CONTROLLER_DEG
from sim.twin_eval import sample_cloud

FK_CHECK = (np.array([0.5685, 0.0059, 0.4146]), 0.0005)  # ../shared/facts/yumi.md, flange at q=0
OBSTACLE_MODELS = {
    "sampled": ("points sampled on the true plant surfaces (one in every true triangle plus one "
                "per 4 mm square; per-leaf Delaunay meshes), stems/petioles as capsules along "
                "the true centre lines, pot cylinder; true plant pose; site from "
                "config/inspection_site.yaml"),
    "twin": ("the twin pipeline: a cloud from the visible true surfaces (1 point/mm², 1 mm RMS "
             "noise, sim/twin_eval.py) → reconstruction.twin.build_twin → "
             "plans.twin_adapter; true plant pose; site from config/inspection_site.yaml"),
}
TARGETS = {"ik_success": 0.99, "solved_of_feasible": 0.98, "median_planning_s": 0.5}


# ---- the twin's view of a sim plant ---------------------------------------------------------
def sample_surface(mesh: Mesh, spacing: float, rng: np.random.Generator, at_least: int = 40):
    """Points on a mesh: one at random in every triangle (so thin tips and lobes are covered,
    as a splat model covers them), plus uniform ones up to one per ``spacing``² of area."""
    tri = mesh.triangles()
    a = mesh.face_areas()
    n = max(at_least, int(np.ceil(a.sum() / spacing**2)))
    k = np.concatenate([np.arange(len(tri)),
                        rng.choice(len(tri), size=max(0, n - len(tri)), p=a / a.sum())])
    n = len(k)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[k]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def tube_centreline(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Centre line and per-point radius of a tube mesh (sim/plants/tubes.py layout)."""
    V = mesh.vertices
    for sides in range(3, 33):
        m = sides + 1
        if (len(V) - 2) % m:
            continue
        rings = V[:-2].reshape(-1, m, 3)
        if np.allclose(rings[:, 0], rings[:, -1], atol=1e-9):
            c = rings[:, :-1].mean(axis=1)
            r = np.linalg.norm(rings[:, :-1] - c[:, None], axis=2).max(axis=1)
            return c, r
    raise ValueError("not a tube mesh")


def twin_view(plant, rng: np.random.Generator, spacing: float = 0.004) -> PlantObstacles:
    leaves, stems = [], []
    for c in plant.components:
        if c.kind == ComponentKind.LEAF:
            leaves.append(LeafSurface(c.leaf_id, points=sample_surface(c.mesh, spacing, rng)))
        elif c.kind in (ComponentKind.MAIN_STEM, ComponentKind.SIDE_STEM, ComponentKind.PETIOLE):
            cl, r = tube_centreline(c.mesh)
            name = (f"petiole-{c.leaf_id}" if c.kind == ComponentKind.PETIOLE else f"stem-{c.id}")
            for k in range(len(cl) - 1):
                stems.append(StemTube(f"{name}#{k}", cl[k:k + 2], float(max(r[k], r[k + 1]))))
    pot = PotCylinder(plant.pot.radius_top, plant.pot.height)
    return PlantObstacles(leaves, stems, pot, meta={"source": "points sampled on true surfaces",
                                                     "spacing_m": spacing})


def reconstructed_view(plant, seed: int) -> PlantObstacles:
    """The obstacle world from the real twin pipeline: a cloud sampled from the visible true
    surfaces (1 point/mm², 1 mm RMS noise; sim/twin_eval.py) → reconstruction.twin → adapter."""
    sc = sample_cloud(plant, seed=seed)
    cloud = Cloud(sc.points, sc.colors, np.ones(len(sc.points), bool), "points", np.eye(3))
    return plant_obstacles_from_twin(build_twin(cloud))


def leaf_model_error(plant, model: PlantObstacles) -> tuple[float, float]:
    """(worst, 99th percentile) distance (m) from a true leaf vertex to the nearest modelled
    leaf surface: how far the obstacle model is off (a missed leaf shows here)."""
    bary = [(a / 6, b / 6) for a in range(7) for b in range(7 - a)]
    samples = []
    for lf in model.leaves:
        if lf.vertices is not None and lf.faces is not None and len(lf.faces):
            V, F = np.asarray(lf.vertices, float), np.asarray(lf.faces)
        else:
            V, F = leaf_surface_mesh(lf.points)
        T = V[F]
        samples += [T[:, 0] * (1 - u - v) + T[:, 1] * u + T[:, 2] * v for u, v in bary]
    if not samples:
        return float("inf"), float("inf")
    true = np.concatenate([c.mesh.vertices for c in plant.components
                           if c.kind == ComponentKind.LEAF])
    d, _ = cKDTree(np.concatenate(samples)).query(true)
    return float(d.max()), float(np.percentile(d, 99))


def truth_world(robot: RobotModel, site, plant, T_world_plant) -> CollisionWorld:
    """The true plant meshes (and the pot as the solid it is), no clearance."""
    w = CollisionWorld(robot, site.obstacles, clearance=0.0)
    R, t = T_world_plant[:3, :3], T_world_plant[:3, 3]
    for c in plant.components:
        if c.kind == ComponentKind.SOIL:
            continue
        name = {ComponentKind.LEAF: f"leaf-{c.leaf_id}",
                ComponentKind.PETIOLE: f"petiole-{c.leaf_id}"}.get(c.kind, f"{c.kind.value}-{c.id}")
        w.add(mesh_obstacle(name, c.mesh.vertices @ R.T + t, c.mesh.faces))
    w.add(cylinder_obstacle("pot-solid", t[:2], plant.pot.radius_top, t[2],
                            t[2] + plant.pot.height, kind="pot", plant=True))
    return w


def facing_angle(site, T_turntable_plant, centre_plant, robot: RobotModel) -> float:
    """Turntable angle that puts the leaf centre on the arm's side of the plant."""
    p = (T_turntable_plant @ np.r_[centre_plant, 1.0])[:2]
    base = robot.T_world_base[:2, 3] - site.turntable_position[:2]
    return float(np.arctan2(base[1], base[0]) - np.arctan2(p[1], p[0]))


# ---- figures --------------------------------------------------------------------------------
def kinematics_figures(robot: RobotModel, n: int, seed: int) -> dict:
    base = RobotModel()  # in yumi_base_link = yumi_body
    flange = base.fk(np.zeros(7), "gripper_r_base")[:3, 3]
    ik = IKSolver(base, seed=seed)
    rng = np.random.default_rng(seed)
    pe, re, ok, t_ik = [], [], 0, []
    for _ in range(n):
        T = base.fk(rng.uniform(base.lower, base.upper))
        t0 = time.perf_counter()
        try:
            q = ik.solve(T).q
            p, r = pose_error(base.fk(q), T)
        except UnreachableError:
            p, r = np.inf, np.inf
        t_ik.append(time.perf_counter() - t0)
        pe.append(p)
        re.append(r)
        ok += p <= 0.0005 and r <= np.radians(0.1)
    return {"fk_flange_at_zero_m": flange.round(5).tolist(),
            "fk_check_error_mm": float(1000 * np.linalg.norm(flange - FK_CHECK[0])),
            "ik_poses": n, "ik_success": ok / n,
            "ik_median_s": float(np.median(t_ik)),
            "ik_worst_success_mm": float(1000 * max(p for p in pe if np.isfinite(p)))}


def run_queries(station_cfg: dict, presets, seed: int, recheck_step: float, settings,
                obstacles: str = "sampled"):
    site = load_inspection_site(station_cfg)
    robot = RobotModel(T_world_base=site.T_world_base)
    ik = IKSolver(robot, seed=seed)
    limits = JointLimits(robot.lower, robot.upper, robot.velocity * site.speed_scale,
                         site.acceleration if site.acceleration is not None else robot.velocity)
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           self_clearance=site.self_clearance, workspace=site.workspace)
    planner = JointPlanner(world, settings)
    seed_ompl(seed)
    home = controller_deg_to_urdf_rad(np.asarray(HOME_CONTROLLER_DEG))
    placement = (station_cfg.get("sim") or {}).get("placement") or {}
    off = placement.get("offset_xy", [0.0, 0.0])
    T_tt_plant = rot_z(np.radians(float(placement.get("yaw_deg", 0.0))))
    T_tt_plant[:2, 3] = off
    rng = np.random.default_rng(seed)
    rows, model_error = [], {}
    for preset in presets:
        plant = build_plant(preset)
        twin = twin_view(plant, rng) if obstacles == "sampled" else reconstructed_view(plant, seed)
        model_error[preset] = leaf_model_error(plant, twin)
        for lf in twin.leaves:
            c_plant, n_plant = leaf_frame(lf.points)
            angle = facing_angle(site, T_tt_plant, c_plant, robot)
            T_world_plant = site.T_world_turntable(angle) @ T_tt_plant
            world.set_plant(twin, T_world_plant)
            truth = truth_world(robot, site, plant, T_world_plant)
            R, t = T_world_plant[:3, :3], T_world_plant[:3, 3]
            centre, normal = R @ c_plant + t, R @ n_plant
            for side in ("below", "above"):
                row = {"preset": preset, "leaf": lf.leaf_id, "side": side}
                goals = approach_goals(world, centre, normal, side, 0.05, (0, 25, -25, 50, -50))
                t0, c0 = time.perf_counter(), time.process_time()
                try:
                    tr = plan_transit_to(world, planner, ik, home, goals, tries=8)
                    path = tr.path
                except (UnreachableError, GoalInCollisionError) as e:
                    row.update(feasible=False, reason=type(e).__name__)
                    rows.append(row)
                    continue
                except NoPathError as e:
                    row.update(feasible=True, solved=False, reason=str(e)[:120],
                               total_s=time.perf_counter() - t0)
                    rows.append(row)
                    continue
                total, cpu = time.perf_counter() - t0, time.process_time() - c0
                row.update(feasible=True, solved=True, planner=path.planner,
                           joint_planning_s=path.planning_time, planning_s=total,
                           joint_planning_cpu_s=path.planning_cpu, planning_cpu_s=cpu,
                           straight_approach=tr.approach is not None,
                           waypoints=len(path.waypoints))
                pieces = [path.waypoints] + ([tr.approach] if tr.approach is not None else [])
                row.update(limit_violations=[], truth_collisions=[], max_tool_spacing_m=0.0,
                           duration_s=0.0)
                for P in pieces:  # transit and approach: no contact allowed
                    try:  # as plan_leaf_inspection does: timed, then checked in the twin world
                        traj = timed_and_checked(world, P, limits, frozenset(),
                                                 world.plant_points(), None, settings.step)
                        row["duration_s"] += float(traj.times[-1])
                        row["limit_violations"] += limit_violations(traj, limits)
                        Q = traj.positions
                    except PlanningError as e:
                        row["timing_error"] = str(e)
                        Q = P
                    bad = path_collisions(truth, Q, recheck_step)
                    row["truth_collisions"] += sorted({f"{h.link}–{h.obstacle}"
                                                       for _, _, hs in bad for h in hs})
                    row["max_tool_spacing_m"] = max(row["max_tool_spacing_m"],
                                                    max_tool_spacing(robot, Q, recheck_step))
                rows.append(row)
        print(f"  {preset}: {sum(r['preset'] == preset for r in rows)} queries", flush=True)
    return rows, model_error


def site_clearance(station_cfg: dict) -> float:
    return load_inspection_site(station_cfg).clearance


def summarise(rows: list[dict]) -> dict:
    feas = [r for r in rows if r.get("feasible")]
    solved = [r for r in feas if r.get("solved")]
    pt = [r["planning_s"] for r in solved]
    tt = [r["joint_planning_s"] for r in solved]
    pc = [r["planning_cpu_s"] for r in solved]
    tc = [r["joint_planning_cpu_s"] for r in solved]
    return {
        "queries": len(rows), "feasible": len(feas), "solved": len(solved),
        "solved_of_feasible": len(solved) / max(len(feas), 1),
        "median_planning_s": float(np.median(pt)) if pt else None,
        "p95_planning_s": float(np.percentile(pt, 95)) if pt else None,
        "median_joint_planning_only_s": float(np.median(tt)) if tt else None,
        "median_planning_cpu_s": float(np.median(pc)) if pc else None,
        "p95_planning_cpu_s": float(np.percentile(pc, 95)) if pc else None,
        "median_joint_planning_only_cpu_s": float(np.median(tc)) if tc else None,
        "straight_approaches": sum(bool(r.get("straight_approach")) for r in solved),
        "direct_paths": sum(r.get("planner") == "direct" for r in solved),
        "paths_colliding_with_truth": sum(bool(r.get("truth_collisions")) for r in solved),
        "timed_with_limit_violations": sum(bool(r.get("limit_violations")) for r in solved),
        "timing_errors": sum("timing_error" in r for r in solved),
        "max_recheck_tool_spacing_m": max((r["max_tool_spacing_m"] for r in solved), default=None),
        "infeasible_reasons": {k: sum(r.get("reason") == k for r in rows if not r.get("feasible"))
                               for k in ("UnreachableError", "GoalInCollisionError")},
    }


def run(station_cfg: dict, json_path=None, presets=None, seed: int = 0, ik_poses: int = 1000,
        recheck_step: float = 0.001, print_table: bool = True, obstacles: str = "sampled") -> dict:
    presets = list(presets or preset_names())
    settings = PlannerSettings()
    kin = kinematics_figures(RobotModel(), ik_poses, seed)
    t0 = time.perf_counter()
    rows, model_error = run_queries(station_cfg, presets, seed, recheck_step, settings,
                                    obstacles)
    fig = {"kinematics": kin, **summarise(rows), "bench_seconds": time.perf_counter() - t0,
           "load_average_at_end": list(os.getloadavg())}
    by = {p: summarise([r for r in rows if r["preset"] == p]) for p in presets}
    fig["per_preset"] = {p: {k: v for k, v in s.items() if k in (
        "queries", "feasible", "solved", "median_planning_s", "paths_colliding_with_truth")}
        for p, s in by.items()}
    for p in presets:
        fig["per_preset"][p]["leaf_model_error_max_m"] = model_error[p][0]
        fig["per_preset"][p]["leaf_model_error_p99_m"] = model_error[p][1]
    fig["leaf_model_error_max_m"] = max(e[0] for e in model_error.values())
    fig["leaf_model_error_p99_worst_preset_m"] = max(e[1] for e in model_error.values())
    fig["meets_targets"] = bool(
        kin["ik_success"] >= TARGETS["ik_success"] and kin["fk_check_error_mm"] <= 0.5
        and fig["solved_of_feasible"] >= TARGETS["solved_of_feasible"]
        and fig["median_planning_s"] is not None
        and fig["median_planning_s"] <= TARGETS["median_planning_s"]
        and fig["paths_colliding_with_truth"] == 0 and fig["timed_with_limit_violations"] == 0)
    fig["failures"] = [r for r in rows if r.get("feasible") and not r.get("solved")
                       or r.get("truth_collisions") or r.get("limit_violations")
                       or "timing_error" in r][:30]
    fig["per_side"] = {side: {k: v for k, v in summarise(
        [r for r in rows if r["side"] == side]).items()
        if k in ("queries", "feasible", "solved", "infeasible_reasons")}
        for side in ("below", "above")}
    rows_t = [
        ("FK flange at q=0", f"{kin['fk_flange_at_zero_m']} m (facts: 0.5685 0.0059 0.4146), "
                             f"{kin['fk_check_error_mm']:.2f} mm off"),
        ("IK reachable poses within 0.5 mm / 0.1°",
         f"{100 * kin['ik_success']:.1f}% of {kin['ik_poses']} (≥ 99%), median "
         f"{1000 * kin['ik_median_s']:.1f} ms"),
        ("approach queries / feasible / solved",
         f"{fig['queries']} / {fig['feasible']} / {fig['solved']}"),
        ("solved of feasible", f"{100 * fig['solved_of_feasible']:.1f}% (≥ 98%)"),
        ("planning time median / p95",
         f"{fig['median_planning_s']:.3f} / {fig['p95_planning_s']:.3f} s (≤ 0.5 median; goal "
         f"IK + straight approach + joint path); joint path alone "
         f"{fig['median_joint_planning_only_s']:.3f} s"
         if fig["median_planning_s"] is not None else "no paths"),
        ("planning CPU time median / p95",
         f"{fig['median_planning_cpu_s']:.3f} / {fig['p95_planning_cpu_s']:.3f} s; joint path "
         f"alone {fig['median_joint_planning_only_cpu_s']:.3f} s (machine shared: wall ≫ CPU)"
         if fig["median_planning_s"] is not None else "no paths"),
        ("joint paths straight (no sampling needed)", f"{fig['direct_paths']} of {fig['solved']}"),
        ("with a straight tool approach", f"{fig['straight_approaches']} of {fig['solved']}"),
        ("paths touching the true plant (1 mm re-check)",
         f"{fig['paths_colliding_with_truth']} (max checked tool spacing "
         f"{1000 * (fig['max_recheck_tool_spacing_m'] or 0):.2f} mm)"),
        ("true leaf vertex to the leaf model, worst / p99",
         f"{1000 * fig['leaf_model_error_max_m']:.1f} / "
         f"{1000 * fig['leaf_model_error_p99_worst_preset_m']:.1f} mm (clearance "
         f"{1000 * site_clearance(station_cfg):.0f} mm)"),
        ("timed paths breaking limits / timing errors",
         f"{fig['timed_with_limit_violations']} / {fig['timing_errors']}"),
        ("infeasible (no reachable / no free goal)",
         f"{fig['infeasible_reasons']['UnreachableError']} / "
         f"{fig['infeasible_reasons']['GoalInCollisionError']}"),
    ]
    for side, s in fig["per_side"].items():
        rows_t.append((f"  tool {side} the leaf centre",
                       f"{s['queries']} q, {s['feasible']} feasible, {s['solved']} solved"))
    for p, s in fig["per_preset"].items():
        rows_t.append((f"  {p}", f"{s['queries']} q, {s['feasible']} feasible, {s['solved']} "
                                 f"solved, median {s['median_planning_s'] or 0:.3f} s, "
                                 f"{s['paths_colliding_with_truth']} touching truth"))
    settings_d = {"presets": presets, "seed": seed, "planner": settings.planner,
                  "planner_time_limit_s": settings.time_limit, "check_step_m": settings.step,
                  "recheck_step_m": recheck_step, "standoff_m": 0.05,
                  "goal_yaws_deg": [0, 25, -25, 50, -50], "obstacles": obstacles,
                  "obstacle_model": OBSTACLE_MODELS[obstacles],
                  "targets": TARGETS}
    if print_table:
        print(format_table(rows_t, "planning: approach queries on the eight presets"))
    return write_json(json_path, "planning", settings_d, fig)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("planning", help="kinematics and approach planning on the presets, "
                                             "paths re-checked against the true plant meshes")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--presets", nargs="*", default=None)
    b.add_argument("--ik-poses", type=int, default=1000)
    b.add_argument("--obstacles", choices=sorted(OBSTACLE_MODELS), default="sampled",
                   help="plant model: points sampled on the true surfaces, or the full twin "
                        "pipeline on a sampled cloud")
    b.set_defaults(func=lambda a: run(load_station_cfg(a.station), json_path=a.json,
                                      presets=a.presets, ik_poses=a.ik_poses,
                                      obstacles=a.obstacles) and 0)
