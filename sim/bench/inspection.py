"""Inspection bench (issue 7, the paper's Table III): leaves lifted/pushed, hidden sides observed
at ≥ 75 %, broken leaves, contacts with anything but the target, skipped leaves with reasons and
|measured − true| coverage — ours (plans.inspection_policy auto mode, closed loop) beside the
paper's heuristic (mode "paper", open loop), on the same plants, leaves and registration.

Per preset: a fresh simulated station (sensor noise, slip, neighbour contact and breakage in the
leaf mechanics all on), the plant carried to the inspection plate at a random offset and yaw;
the twin built from a cloud sampled on the true surfaces (sim.twin_eval.sample_cloud →
reconstruction.twin, as ``bench planning --obstacles twin``); the plant registered from the
inspection camera's images (reconstruction.registration) with T_base_cam from the hand-eye
bench's accuracy (truth perturbed by the worst error that bench measured, see
docs/bench/registration.json) — and then a registration error of 2 mm / 0.5° (configurable) put
on top, as the issue's realism default.  Leaves: twin leaves matched to a true leaf longer than
5 cm.  Truth (deflections, breaks, true coverage with sim/coverage_truth.py) is read here only.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from drivers.interfaces import ContactDetected, DeviceError, JointLimits
from drivers.yumi_joint_order import controller_deg_to_urdf_rad
from plans.errors import PlanningError
from plans.inspection_loop import LeafInspection
from plans.inspection_policy import InspectionContext, PolicySettings, Skip
from plans.robot_model import RobotModel
from plans.site import load_inspection_site
from reconstruction.registration import register_at_inspection
from reconstruction.twin.assemble import build_twin
from reconstruction.twin.loading import Cloud
from sim.bench import format_table, write_json
from sim.coverage_truth import true_coverage
from sim.plants.presets import preset_names
from sim.robot_site import HOME_CONTROLLER_DEG
from sim.station import build_sim_station
from sim.twin_eval import match_leaves, sample_cloud
from sim.world import rot_z

HAND_EYE_ERROR = (0.107e-3, np.radians(0.021))  # worst of docs/bench/registration.json
TARGETS = {"lifted": 0.95, "observed": 0.90, "broken": 0, "foreign_contacts": 0,
           "measured_vs_true": 0.05}
MIN_LENGTH = 0.05


def _perturb(T: np.ndarray, dist: float, ang: float, rng) -> np.ndarray:
    """``T`` moved by exactly ``dist`` m and turned by ``ang`` rad about random axes."""
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
    D = np.eye(4)
    D[:3, :3], D[:3, 3] = R, dist * t
    return D @ T


def _pose_err(A, B) -> tuple[float, float]:
    D = np.linalg.inv(A) @ B
    c = np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arccos(c)))


def call(device, method, *args, **kwargs):
    """The bench's direct device call (the station passes its journaling bus instead)."""
    return getattr(device, method)(*args, **kwargs)


def preset_seed(seed: int, preset: str, i: int) -> int:
    """The seed a preset's plant pose, noise and planning draw from: ``seed`` plus the preset's
    place among the built-in presets (its place in this run's list for another plant), so a
    run of some presets (``--presets``) sees the same plants as the run of all eight."""
    names = preset_names()
    return seed + (names.index(preset) if preset in names else i)


def setup_preset(station_cfg, preset: str, seed: int, reg_noise: tuple[float, float]):
    st = build_sim_station(station_cfg, plant_name=preset, seed=seed)
    rng = np.random.default_rng([seed, 7])
    T_tt_plant = rot_z(rng.uniform(-np.pi, np.pi))
    T_tt_plant[:2, 3] = rng.uniform(-0.01, 0.01, 2)
    st.world.move_plant("inspection", T_tt_plant)
    plant = st.world.plant
    t0 = time.perf_counter()
    sc = sample_cloud(plant, seed=seed)
    twin = build_twin(Cloud(sc.points, sc.colors, np.ones(len(sc.points), bool), "points",
                            np.eye(3)))
    twin_s = time.perf_counter() - t0
    match = match_leaves(plant, sc.truth, twin.labels, [c.id for c in twin.leaves()])
    true_of = {tw: lid for lid, (tw, _) in match.items()}
    return st, twin, true_of, twin_s, rng


def bench_leaves(st, twin, true_of: dict, max_leaves: int | None) -> list[int]:
    """The twin leaves the bench inspects: matched to a true leaf longer than MIN_LENGTH, the
    first ``max_leaves`` of them (every bench that reports on "the bench's leaves" uses this)."""
    leaves = [c.id for c in twin.leaves() if c.id in true_of
              and st.world.plant.leaf(true_of[c.id]).length > MIN_LENGTH]
    return leaves if max_leaves is None else leaves[:max_leaves]


def register_plant_pose(st, rng, reg_noise):
    arm, cam = st.arm, st.inspection_camera
    T_base_cam_true = np.linalg.inv(arm.T_world_base) @ cam.camera.T_world_cam
    T_base_cam = _perturb(T_base_cam_true, *HAND_EYE_ERROR, rng)
    reg = register_at_inspection(st.inspection_turntable, cam, T_base_cam=T_base_cam)
    reg.T_turntable_plant = _perturb(reg.T_turntable_plant, *reg_noise, rng)
    enc = st.inspection_turntable.status().angle
    truth = np.linalg.inv(arm.T_world_base) @ st.world.T_world_plant()
    err = _pose_err(reg.T_base_plant(enc), truth)
    return reg, T_base_cam, {"plant_in_base_error_mm": err[0] * 1000,
                             "plant_in_base_error_deg": err[1]}


def _side_sign(side: str) -> float:
    return 1.0 if side == "underside" else -1.0


def inspect_leaf(st, ctx, leaf_id: int, true_id: int, mode: str, attempts: int,
                 threshold: float) -> dict:
    """One leaf, one mode: the loop driven step by step, truth read between the steps."""
    world, mech, cam = st.world, st.world.mechanics, st.inspection_camera
    mech.reset()
    li = LeafInspection(ctx, leaf_id, mode, threshold, attempts if mode != "paper" else 1)
    t0 = time.perf_counter()
    row = {"leaf": leaf_id, "true_leaf": true_id, "mode": mode, "attempts": []}
    r = li.choose()
    if isinstance(r, Skip):
        row.update(outcome="skipped", reason=r.reason, seconds=time.perf_counter() - t0)
        return row
    rest_true = None
    while True:
        ch = li.choice
        a = {"params": ch.params.to_json(), "predicted": ch.predicted_coverage,
             "predicted_turn_deg": None if ch.rest_turn is None
             else float(np.degrees(ch.rest_turn))}
        try:
            li.align(call, st.inspection_turntable, arm=st.arm, camera=cam)
            if rest_true is None:
                rest_true = true_coverage(world, cam, true_id, ch.side)
            li.position(call, st.arm)
            li.manipulate(call, st.arm)
            defl = mech.deflection(true_id)
            a["deflection_deg"] = float(np.degrees(defl))
            a["true"] = true_coverage(world, cam, true_id, ch.side)
            rec = li.capture(call, cam)
            motion = getattr(ch.prediction, "motion", None)
            if motion is not None:
                a.update(hinge_error(world, true_id, motion))
            a["measured"] = rec["measured_coverage"]
            a["fitted_turn_deg"] = rec.get("fitted_turn_deg")
            a["measure_notes"] = rec.get("measure_notes", [])  # why a measurement read so
            slips = [e for e in mech.events if e.kind == "slip" and e.leaf_id == true_id]
            a["slips"] = len(slips)
            a["slip_reasons"] = [e.reason for e in slips]  # "angle" | "edge" (mechanics)
            a["slip_turns_deg"] = [float(np.degrees(e.angle)) for e in slips]  # the leaf's turn
            #   as it slipped: near 0 the tool's first touch, later the blade slid off it
            a["neighbours_moved"] = [int(lf.leaf_id) for lf in world.plant.leaves
                                     if lf.leaf_id != true_id
                                     and abs(mech.deflection(lf.leaf_id)) > np.radians(2)]
            li.retract(call, st.arm)
        except ContactDetected as e:
            a["foreign_contact"] = str(e)[:300]
            a["contacts"] = sorted({c.obj for c in (e.contacts or [])})
            a["broken"] = broken_now(world)
            row["attempts"].append(a)
            _reset_arm(st, ctx)
            break
        except (DeviceError, PlanningError) as e:
            a["error"] = f"{type(e).__name__}: {str(e)[:300]}"
            a["broken"] = broken_now(world)
            row["attempts"].append(a)
            _reset_arm(st, ctx)
            break
        sign = 1.0 if ch.params.primitive == "lift" else -1.0
        a["moved"] = bool(sign * defl >= max(np.radians(5), 0.5 * abs(ch.params.beta)))
        a["broken"] = broken_now(world)
        row["attempts"].append(a)
        mech.reset()  # the next attempt starts from an intact plant (breaks are counted)
        if not li.adjust(rec):
            if li.skip is not None:  # a retry was wanted and no plan was found for it
                row["retry_skipped"] = li.skip.reason
            break
    row["broken"] = sorted({b for a in row["attempts"] for b in a.get("broken", [])})
    row["rest_true"] = rest_true
    row["outcome"] = li.outcome
    row["seconds"] = time.perf_counter() - t0
    return row


def hinge_error(world, true_id: int, motion) -> dict:
    """How far the hinge the attempt was planned about (the twin's petiole start, or one fitted
    to an earlier attempt) lies from the true attachment, across the true hinge axis (along it
    a hinge moves nothing), and how far its axis is turned from the true one: the twin's error
    the measurement's fit has to absorb (a hinge 2 cm off moves a leaf turned 40° by 1.4 cm)."""
    lt = world.plant.leaf(true_id)
    ax = np.asarray(lt.hinge_axis, float)
    e = np.asarray(motion.hinge, float) - np.asarray(lt.attachment, float)
    across = e - ax * (e @ ax)
    cos = abs(float(np.asarray(motion.axis, float) @ ax))
    return {"hinge_error_mm": float(1e3 * np.linalg.norm(across)),
            "hinge_axis_error_deg": float(np.degrees(np.arccos(min(cos, 1.0))))}


def broken_now(world) -> list[int]:
    return sorted(int(lf.leaf_id) for lf in world.plant.leaves
                  if world.mechanics.is_broken(lf.leaf_id))


def _reset_arm(st, ctx) -> None:
    """Bench only: after a stop the sim arm is put back at park (an operator's job)."""
    arm = st.arm
    if hasattr(arm, "reset_estop"):
        arm.reset_estop()
    arm._q = np.asarray(ctx.q_park, float).copy()
    st.world.mechanics.reset()


def summarise(rows: list[dict]) -> dict:
    att = [r for r in rows if r["outcome"] != "skipped"]
    moved = [r for r in att if any(a.get("moved") for a in r["attempts"])]

    def best(r):  # the image the loop keeps: highest measured coverage
        ok = [a for a in r["attempts"] if "measured" in a]
        return max(ok, key=lambda a: a["measured"]) if ok else None

    observed = [r for r in moved if best(r) is not None and best(r)["true"] >= 0.75]
    errs = [abs(a["measured"] - a["true"]) for r in att for a in r["attempts"] if "measured" in a]
    hinge = [a["hinge_error_mm"] for r in att for a in r["attempts"] if "hinge_error_mm" in a]
    foreign = [r for r in att if any("foreign_contact" in a for a in r["attempts"])]
    broken = sorted({(r["leaf"], b) for r in att for b in r.get("broken", [])})
    reasons = Counter(r["reason"].split(":")[0] for r in rows if r["outcome"] == "skipped")
    return {"leaves": len(rows), "attempted": len(att), "lifted_pushed": len(moved),
            "observed": len(observed),
            "lifted_rate": len(moved) / max(len(att), 1),
            "observed_rate": len(observed) / max(len(moved), 1),
            "broken": len(broken), "foreign_contacts": len(foreign),
            "skipped": len(rows) - len(att), "skip_reasons": dict(reasons),
            "retries_without_plan": dict(Counter(r["retry_skipped"].split(":")[0]
                                                 for r in att if "retry_skipped" in r)),
            "motions": sum(len(r["attempts"]) for r in att),
            "measured_vs_true_mean": float(np.mean(errs)) if errs else None,
            "measured_vs_true_max": float(np.max(errs)) if errs else None,
            "hinge_error_mm_median": float(np.median(hinge)) if hinge else None,
            "hinge_error_mm_max": float(np.max(hinge)) if hinge else None,
            "errors": sum(any("error" in a for a in r["attempts"]) for r in att),
            "seconds": float(sum(r["seconds"] for r in rows))}


def run(station_cfg: dict, *, presets=None, seed: int = 0, max_leaves: int | None = None,
        attempts: int = 3, threshold: float = 0.75, reg_noise=(0.002, 0.5 * np.pi / 180),
        modes=("ours", "paper"), json_path: Path | None = None) -> dict:
    presets = list(presets or preset_names())
    site = load_inspection_site(station_cfg)
    robot = RobotModel(T_world_base=site.T_world_base)
    limits = JointLimits(robot.lower, robot.upper, robot.velocity * site.speed_scale,
                         site.acceleration if site.acceleration is not None else robot.velocity)
    park = station_cfg["inspection"]["arm"].get("park_deg", HOME_CONTROLLER_DEG)
    q_park = controller_deg_to_urdf_rad(np.asarray(park, float))
    rows, per_preset = [], {}
    t_all = time.perf_counter()
    for i, preset in enumerate(presets):
        ps = preset_seed(seed, preset, i)
        st, twin, true_of, twin_s, rng = setup_preset(station_cfg, preset, ps, reg_noise)
        with st:
            reg, T_base_cam, reg_err = register_plant_pose(st, rng, reg_noise)
            ctx = InspectionContext(
                twin, reg, T_base_cam, st.inspection_camera.intrinsics, site, robot, limits,
                q_park, seed=ps, settings=PolicySettings(),
                contact_names=lambda tid, m=true_of: (f"leaf-{m[tid]}",))
            leaves = bench_leaves(st, twin, true_of, max_leaves)
            for lid in leaves:
                for mode in modes:
                    r = inspect_leaf(st, ctx, lid, true_of[lid], "auto" if mode == "ours"
                                     else "paper", attempts, threshold)
                    r.update(preset=preset, method=mode)
                    rows.append(r)
                    last = r["attempts"][-1] if r["attempts"] else {}
                    print(f"  {preset} leaf {lid} {mode}: {r['outcome']} "
                          f"{r.get('reason', '')[:80]} pred {last.get('predicted', 0):.2f} "
                          f"meas {last.get('measured', float('nan')):.2f} "
                          f"true {last.get('true', float('nan')):.2f} "
                          f"({r['seconds']:.0f} s)", flush=True)
        per_preset[preset] = {"registration": reg_err, "twin_s": twin_s,
                              "twin_leaves": len(twin.leaves()), "inspected": len(leaves)}
    fig = {m: summarise([r for r in rows if r["method"] == m]) for m in modes}
    for p in presets:
        per_preset[p].update({m: summarise([r for r in rows if r["method"] == m
                                            and r["preset"] == p]) for m in modes})
    fig.update(per_preset=per_preset, rows=rows, bench_seconds=time.perf_counter() - t_all,
               load_average_at_end=list(os.getloadavg()), targets=TARGETS)
    if "ours" in fig:
        o = fig["ours"]
        fig["meets_targets"] = bool(
            o["attempted"] and o["lifted_rate"] >= TARGETS["lifted"]
            and o["observed_rate"] >= TARGETS["observed"] and o["broken"] == 0
            and o["foreign_contacts"] == 0 and o["measured_vs_true_mean"] is not None
            and o["measured_vs_true_mean"] <= TARGETS["measured_vs_true"])
    table = []
    for p in presets:
        for m in modes:
            s = per_preset[p][m]
            table.append((f"{p} [{m}]", f"lifted/pushed {s['lifted_pushed']}/{s['attempted']}  "
                                        f"observed {s['observed']}/{s['lifted_pushed']}  "
                                        f"broken {s['broken']}  foreign contacts "
                                        f"{s['foreign_contacts']}  skipped {s['skipped']}"))
    for m in modes:
        s = fig[m]
        mvt = s["measured_vs_true_mean"]
        table.append((f"ALL [{m}]",
                      f"lifted/pushed {s['lifted_pushed']}/{s['attempted']} "
                      f"({100 * s['lifted_rate']:.1f}%)  observed ≥75% {s['observed']}/"
                      f"{s['lifted_pushed']} ({100 * s['observed_rate']:.1f}%)  broken "
                      f"{s['broken']}  foreign contacts {s['foreign_contacts']}  skipped "
                      f"{s['skipped']} {s['skip_reasons']}  |meas−true| mean "
                      f"{'n/a' if mvt is None else f'{mvt:.3f}'}  motions {s['motions']}  "
                      + ("" if s["hinge_error_mm_median"] is None else
                         f"hinge off {s['hinge_error_mm_median']:.0f} mm (median)  ")
                      + f"{s['seconds']:.0f} s"))
    print(format_table(table, "inspection (Table III layout): ours vs the paper's heuristic"))
    settings = {"presets": presets, "seed": seed, "max_leaves": max_leaves,
                "attempts": attempts, "threshold": threshold,
                "registration_noise": {"mm": reg_noise[0] * 1000,
                                       "deg": float(np.degrees(reg_noise[1]))},
                "hand_eye_error": {"mm": HAND_EYE_ERROR[0] * 1000,
                                   "deg": float(np.degrees(HAND_EYE_ERROR[1]))},
                "min_leaf_length_m": MIN_LENGTH, "modes": list(modes),
                "policy": {k: (float(v) if isinstance(v, float) else v)
                           for k, v in vars(PolicySettings()).items()}}
    return write_json(json_path, "inspection", settings, fig)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("inspection", help="leaf lifting/pushing and view coverage on the "
                                               "presets vs the paper's heuristic (Table III)")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--presets", nargs="+", default=None)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--max-leaves", type=int, default=None, help="per preset (a quick run)")
    b.add_argument("--attempts", type=int, default=3)
    b.add_argument("--threshold", type=float, default=0.75)
    b.add_argument("--reg-noise-mm", type=float, default=2.0)
    b.add_argument("--reg-noise-deg", type=float, default=0.5)
    b.add_argument("--modes", nargs="+", default=["ours", "paper"], choices=["ours", "paper"])
    b.set_defaults(func=lambda a: run(
        load_station_cfg(a.station), presets=a.presets, seed=a.seed, max_leaves=a.max_leaves,
        attempts=a.attempts, threshold=a.threshold,
        reg_noise=(a.reg_noise_mm / 1000, np.radians(a.reg_noise_deg)), modes=tuple(a.modes),
        json_path=a.json) and 0)

