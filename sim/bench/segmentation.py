"""Segmentation benchmark: the twin against the simulated plants' truth (paper Table II).

Per preset and source — point clouds sampled from the true surfaces, and reconstructions
(a ``splats.ply`` per preset, if given with ``--splats DIR``) — it runs ``analyze`` twice:
ours (our detector and surface measures) and the paper's (its detection rule, box and
ellipse measures), and reports leaves segmented / detected, false detections and the MAE /
MRE of length, width, area and height.  It also times ``analyze`` on a 30 000-point cloud.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from reconstruction.twin import analyze
from reconstruction.twin.analyze import analyze_cloud
from reconstruction.twin.loading import load_input
from reconstruction.twin.ply import write_ply
from sim.bench import format_table, write_json
from sim.plants.generator import build_plant
from sim.plants.presets import get_preset, preset_names
from sim.scan_visibility import seen_leaves
from sim.twin_eval import DENSITY, NOISE, evaluate, sample_cloud, truth_for_points

METHODS = {"ours": ("ours", "surface"), "paper": ("paper", "paper")}


def _row(name, src, method, ev, secs) -> tuple[str, str]:
    def f(k, fmt):
        v = ev.get(k)
        return "  n/a" if v is None else format(v, fmt)

    return (f"{name:16s} {src:6s} {method:5s}",
            f"seg {ev['segmented']:3d}/{ev['true_leaves']:<3d} det {ev['detected']:3d}/"
            f"{ev['true_leaves']:<3d} false {ev['false_detections']:2d}  "
            f"L {f('length_mae', '5.2f')}/{f('length_mre_pct', '4.1f')}%  "
            f"W {f('width_mae', '5.2f')}/{f('width_mre_pct', '4.1f')}%  "
            f"A {f('area_mae', '5.2f')}/{f('area_mre_pct', '4.1f')}%  "
            f"H {f('height_mae', '4.2f')}  {secs:5.1f} s")


def _totals(per: list[dict]) -> dict:
    t = sum(e["true_leaves"] for e in per)
    out = {"true_leaves": t, "segmented": sum(e["segmented"] for e in per),
           "detected": sum(e["detected"] for e in per),
           "false_detections": sum(e["false_detections"] for e in per)}
    out["segmented_pct"] = 100.0 * out["segmented"] / max(t, 1)
    out["detected_pct"] = 100.0 * out["detected"] / max(t, 1)
    leaves = [lf for e in per for lf in e["leaves"]]
    for k, sc in (("length", 100.0), ("width", 100.0), ("area", 1e4), ("height", 100.0)):
        est = np.array([lf[k][0] for lf in leaves], float)
        tru = np.array([lf[k][1] for lf in leaves], float)
        ok = np.isfinite(est)
        out[f"{k}_mae"] = float(np.abs(est[ok] - tru[ok]).mean() * sc) if ok.any() else None
        out[f"{k}_mre_pct"] = (float((np.abs(est[ok] - tru[ok]) / tru[ok]).mean() * 100)
                               if ok.any() else None)
    return out


def timing_30k(seed: int = 0) -> dict:
    """Seconds for ``analyze`` (read, segment, measure, no writing) on a 30 000-point cloud."""
    p = build_plant("pepper-1")
    full = sample_cloud(p, DENSITY, NOISE, seed)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(full.points), 30000, replace=False)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "cloud30k.ply"
        write_ply(f, full.points[pick], full.colors[pick])
        t0 = time.perf_counter()
        tw = analyze(f, None)
        secs = time.perf_counter() - t0
    return {"points": 30000, "seconds": round(secs, 2), "leaves": len(tw.leaves()),
            "plant": "pepper-1"}


def splats_file(splats: Path, name: str) -> Path | None:
    """The reconstruction of preset ``name`` under ``splats``: ``<name>/splats.ply`` (the
    output of ``botanybot reconstruct --out DIR/<name>``) or ``<name>/splats/splats.ply`` (a
    run directory)."""
    for rel in (Path(name) / "splats.ply", Path(name) / "splats" / "splats.ply"):
        if (Path(splats) / rel).exists():
            return Path(splats) / rel
    return None


def _recon_settings(ply: Path) -> dict:
    """What the reconstruction was trained with (its metrics.json beside the PLY), if there."""
    from reconstruction.splats.train import metrics_beside

    d = metrics_beside(ply)
    out = {"file": str(ply)}
    if d is not None:
        h = d.get("heldout", {})
        out.update({k: d.get(k) for k in ("capture", "iterations", "gaussians", "resolution",
                                          "train_views", "wall_seconds")})
        out.update({k: h.get(k) for k in ("psnr_in_mask", "alpha_iou")})
    return out


def run(plants=None, json_path=None, *, density=DENSITY, noise=NOISE, seed=0,
        splats: Path | None = None, plant_seed: int | None = None,
        station_cfg: dict | None = None) -> dict:
    """``plant_seed``: the generator seed of the plants (None: each preset's own); the
    reconstructions must be of those plants (a simulated station scans ``sim.seed``).  With
    ``station_cfg`` (the simulated station's file), each reconstruction row also counts the
    true leaves that station's scan shows at all (:mod:`sim.scan_visibility`)."""
    plants = list(plants or preset_names())
    rows, fig = [], {"sampled": {m: {} for m in METHODS}, "reconstruction": {m: {} for m in
                                                                          METHODS}}
    recon_note = None
    with tempfile.TemporaryDirectory() as tmp:
        for name in plants:
            p = build_plant(name, plant_seed)
            s = sample_cloud(p, density, noise, seed)
            f = Path(tmp) / f"{name}.ply"
            write_ply(f, s.points, s.colors)
            sources = [("sampled", f, s.truth, None, 0.0)]
            sp = None if splats is None else splats_file(splats, name)
            if sp is not None:
                t0 = time.perf_counter()
                c = load_input(sp)  # the rendered surface, once for both methods
                t_surf = time.perf_counter() - t0
                ok = np.isfinite(c.gaussians).all(1)
                truth = np.full(len(c.gaussians), -1)  # truth per Gaussian, as labels.txt
                truth[ok] = truth_for_points(p, c.gaussians[ok])
                sources.append(("recon", sp, truth, c, t_surf))
                scan = (None if station_cfg is None else seen_leaves(
                    station_cfg, name, get_preset(name).default_seed if plant_seed is None
                    else plant_seed))
            for src, path, truth, cloud, t_surf in sources:
                for m, (det, meas) in METHODS.items():
                    t0 = time.perf_counter()
                    if cloud is None:
                        tw = analyze(path, None, detector=det, measure=meas)
                    else:
                        tw = analyze_cloud(cloud, path, None, detector=det, measure=meas)
                    secs = time.perf_counter() - t0 + t_surf
                    ev = evaluate(p, truth, tw)
                    ev["seconds"] = round(secs, 2)
                    ev["points"] = int(len(truth))
                    if cloud is not None:
                        ev["surface_points"] = int(len(cloud.points))
                        ev["surface_seconds"] = round(t_surf, 2)
                        ev["splats"] = _recon_settings(path)
                        if scan is not None:
                            ev["scan"] = scan
                    key = "sampled" if src == "sampled" else "reconstruction"
                    fig[key][m][name] = ev
                    rows.append(_row(name, src, m, ev, secs))
                    if "scan" in ev and m == "ours":
                        sc = ev["scan"]
                        rows.append((f"{name:16s} scan", f"{sc['seen']} of {sc['leaves']} true "
                                     f"leaves shown with ≥ {sc['seen_px']} px in some view of "
                                     f"{sc['views']}; unseen: " + (", ".join(
                                         f"{u['leaf_id']} ({u['max_px']} px)"
                                         for u in sc["unseen"]) or "none")))
    for key in ("sampled", "reconstruction"):
        for m in METHODS:
            if fig[key][m]:
                fig[key][m]["total"] = _totals(list(fig[key][m].values()))
                t = fig[key][m]["total"]
                scans = [e["scan"] for e in fig[key][m].values() if "scan" in e]
                if scans:
                    t["seen_in_scan"] = sum(sc["seen"] for sc in scans)

                def g(k, fmt, t=t):
                    return "n/a" if t[k] is None else format(t[k], fmt)

                n_pl = len(fig[key][m]) - 1
                rows.append((f"{'TOTAL':16s} {key[:6]:6s} {m:5s}",
                             f"seg {t['segmented_pct']:.1f}%  det {t['detected_pct']:.1f}%  "
                             f"false {t['false_detections']}  L {g('length_mae', '.2f')} cm  "
                             f"W {g('width_mae', '.2f')} cm  A {g('area_mre_pct', '.1f')}%  "
                             f"H {g('height_mae', '.2f')} cm  ({n_pl} of {len(plants)} plants"
                             + (f"; the scans show {t['seen_in_scan']} of {t['true_leaves']} "
                                "leaves" if "seen_in_scan" in t else "") + ")"))
    missing = [n for n in plants if n not in fig["reconstruction"]["ours"]]
    if missing and any(fig["reconstruction"][m] for m in METHODS):
        fig["reconstruction"]["missing"] = missing
        rows.append(("reconstruction rows", f"no splats.ply for: {', '.join(missing)}"))
    if not any(fig["reconstruction"][m] for m in METHODS):
        recon_note = ("not run: give --splats DIR with DIR/<preset>/splats.ply "
                      "reconstructions of the station's plants")
        fig["reconstruction"] = {"available": False, "reason": recon_note}
        rows.append(("reconstruction rows", recon_note))
    fig["timing_30k"] = timing_30k(seed)
    rows.append(("analyze 30 000 points", f"{fig['timing_30k']['seconds']:.1f} s "
                                         "(target ≤ 30 s on 2 cores)"))
    rows.append(("targets", "seg ≥ 95 %, det ≥ 95 %, L MAE ≤ 0.5 cm, W MAE ≤ 0.4 cm, "
                            "A MRE ≤ 10 %"))
    print(format_table(rows, "bench segmentation (MAE cm / MRE %; plants: "
                       + ("preset seeds" if plant_seed is None else f"seed {plant_seed}")
                       + ")"))
    settings = {"plants": plants, "plant_seed": plant_seed if plant_seed is not None else
                "preset default", "density_per_m2": density, "noise_rms_m": noise,
                "seed": seed, "splats": None if splats is None else str(splats),
                "methods": {k: {"detector": v[0], "measure": v[1]} for k, v in METHODS.items()}}
    return write_json(json_path, "segmentation", settings, fig)


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("segmentation", help="twin segmentation, detection and measures "
                                                 "against plant truth (Table II)")
    b.add_argument("plants", nargs="*", default=None)
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--density", type=float, default=DENSITY, help="points per m²")
    b.add_argument("--noise", type=float, default=NOISE, help="m RMS of the point noise")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--splats", type=Path, default=None,
                   help="directory with <preset>/splats.ply (or <preset>/splats/splats.ply) "
                        "reconstructions to score too")
    b.add_argument("--plant-seed", type=int, default=None,
                   help="generator seed of the plants (default: each preset's own; with "
                        "--splats: the station's sim.seed, the plants its scans show)")
    b.set_defaults(func=lambda a: _run_cli(a, load_station_cfg))


def _run_cli(a, load_station_cfg) -> int:
    plant_seed = a.plant_seed
    if plant_seed is None and a.splats is not None:
        sim_cfg = (load_station_cfg(None) or {}).get("sim", {}) or {}
        plant_seed = int(sim_cfg.get("seed", 0))
    run(a.plants or None, a.json, density=a.density, noise=a.noise, seed=a.seed,
        splats=a.splats, plant_seed=plant_seed,
        station_cfg=None if a.splats is None else load_station_cfg(None))
    return 0
