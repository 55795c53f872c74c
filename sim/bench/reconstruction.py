"""`botanybot bench reconstruction`: splats from the simulated pepper-1 96-view scan.

Figures: held-out (every 8th view) in-mask PSNR / SSIM and alpha IoU within the wall-time
budget; the alpha-loss ablation (floater mass with and without the loss, and a side-by-side
picture); the time of one forward+backward with 50k Gaussians against the reference renderer.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import torch

from sim.bench import format_table, write_json
from sim.scan_render import render_scan, write_scan
from sim.station import build_sim_station

PSNR_TARGET, IOU_TARGET, WALL_TARGET_S, FLOATER_RATIO_TARGET = 28.0, 0.95, 600.0, 1 / 3


def render_capture(station_cfg: dict, plant: str, out: Path) -> Path:
    station = build_sim_station(station_cfg, plant_name=plant, with_arm=False)
    with station:
        scan = render_scan(station, stops=24, detect=False, progress=False)
        write_scan(scan, station, out)
    return out


def true_plant(station_cfg: dict, plant: str):
    """The simulated plant the capture shows (same name and seed as build_sim_station)."""
    from sim.plants.generator import build_plant

    return build_plant(plant, int((station_cfg.get("sim", {}) or {}).get("seed", 0)))


def surface_distance(means: np.ndarray, opacities: np.ndarray, plant) -> dict:
    """Distance of Gaussian centres to the plant's true visible surface (dense samples, 1e6
    per m², so ~1 mm spacing): median, 90th percentile, opacity-weighted median."""
    from scipy.spatial import cKDTree

    from sim.twin_eval import sample_cloud

    ref = sample_cloud(plant, density=1e6, noise=0.0, seed=1).points
    d, _ = cKDTree(ref).query(np.asarray(means, np.float64))
    order = np.argsort(d)
    cw = np.cumsum(np.asarray(opacities, np.float64)[order])
    return {"gaussians": len(d), "median_mm": 1e3 * float(np.median(d)),
            "p90_mm": 1e3 * float(np.percentile(d, 90)),
            "opacity_weighted_median_mm": 1e3 * float(d[order][np.searchsorted(cw, cw[-1] / 2)]),
            "within_2mm": float((d <= 0.002).mean())}


def time_rasterizer(views, n_gaussians: int = 50_000, ref_pixels: int = 24, seed: int = 0
                    ) -> dict:
    """One forward+backward of our CPU rasterizer vs the reference renderer (forward only,
    timed on ``ref_pixels`` pixels inside the plant and scaled to the whole image)."""
    from reconstruction.splats.hull import visual_hull
    from reconstruction.splats.rasterize import rasterization
    from reconstruction.splats.reference import render_reference

    rng = np.random.default_rng(seed)
    pts = visual_hull(views, voxel=0.002, coarse=0.008)
    pts = pts[rng.choice(len(pts), n_gaussians, replace=len(pts) < n_gaussians)]
    pts = pts + rng.uniform(-0.001, 0.001, pts.shape)
    v = views[1]
    g = torch.Generator().manual_seed(seed)
    means = torch.tensor(pts, dtype=torch.float32)
    quats = torch.randn(n_gaussians, 4, generator=g)
    scales = 0.002 * torch.exp(0.3 * torch.randn(n_gaussians, 3, generator=g))
    opac = 0.2 + 0.6 * torch.rand(n_gaussians, generator=g)
    colors = torch.rand(n_gaussians, 3, generator=g)
    leaves = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]
    times, pairs = [], 0
    for _ in range(4):
        t0 = time.perf_counter()
        img, acc, meta = rasterization(*leaves, v.viewmat[None], v.K[None], v.width, v.height,
                                       backgrounds=torch.ones(1, 3), backend="cpu")
        (img.sum() + acc.sum()).backward()
        times.append(time.perf_counter() - t0)
        pairs = meta["cameras"][0]["n_pairs"]
    ours = float(np.median(times[1:]))
    ys, xs = np.nonzero(v.coverage.numpy() > 0)
    pick = rng.choice(len(ys), ref_pixels, replace=False)
    args = (means.numpy(), quats.numpy(), scales.numpy(), opac.numpy(), colors.numpy(),
            v.viewmat.numpy(), v.K.numpy(), v.width, v.height)
    t0 = time.perf_counter()
    render_reference(*args, pixels=[])  # projection and sorting of every Gaussian
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    render_reference(*args, pixels=list(zip(xs[pick].tolist(), ys[pick].tolist(),
                                            strict=True)))
    t_px = (time.perf_counter() - t0 - t_setup) / ref_pixels
    ref = t_setup + t_px * v.width * v.height
    return {"gaussians": n_gaussians, "resolution": [v.width, v.height], "pairs": pairs,
            "ours_forward_backward_s": ours, "reference_forward_s_scaled": ref,
            "reference_pixels_timed": ref_pixels, "reference_setup_s": t_setup,
            "reference_s_per_pixel": t_px, "speedup": ref / ours}


def side_by_side(views, models: dict, sh_degree: int, path: Path, index: int = 0,
                 rasterize_mode: str = "antialiased") -> Path:
    """Held-out view: truth | each model, upright (the ZEDs stand on their side), cropped to
    the plant's box (with a margin where floaters show) so the picture stays small."""
    from reconstruction.splats.render import render_view

    v = views[index]
    ys, xs = np.nonzero(v.coverage.numpy() > 0)
    pad = max(v.width, v.height) // 16
    box = (slice(max(0, ys.min() - pad), min(v.height, ys.max() + pad + 1)),
           slice(max(0, xs.min() - pad), min(v.width, xs.max() + pad + 1)))
    panes = [("capture (held out)", v.image.numpy())]
    for name, m in models.items():
        with torch.no_grad():
            rgb, _, _ = render_view(m, v.viewmat, v.K, v.width, v.height, sh_degree=sh_degree,
                                    background=torch.ones(3), rasterize_mode=rasterize_mode)
        panes.append((name, rgb.clamp(0, 1).numpy()))
    out = []
    for name, img in panes:
        up = np.ascontiguousarray(np.rot90((img[box] * 255 + 0.5).astype(np.uint8), 1))
        up = cv2.copyMakeBorder(up, 22, 0, 0, 4, cv2.BORDER_CONSTANT, value=(255, 255, 255))
        cv2.putText(up, name, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
        out.append(up)
    sheet = np.concatenate(out, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def run(station_cfg: dict, *, plant: str = "pepper-1", capture: Path | None = None,
        iterations: int | None = None, json_path=None, figure: Path | None = None,
        ablation: bool = True, progress: bool = True,
        train_limit_s: float | None = WALL_TARGET_S - 40) -> dict:
    from reconstruction.splats.data import load_views, split_views
    from reconstruction.splats.ply import read_ply
    from reconstruction.splats.raster_cpu import resolve_kernel
    from reconstruction.splats.train import TrainConfig, load_checkpoint, reconstruct

    tmp = Path(tempfile.mkdtemp(prefix="bench-reconstruction-"))
    if capture is None:
        capture = render_capture(station_cfg, plant, tmp / "capture")
    cfg = TrainConfig(backend="cpu")  # the trainer's defaults, as `botanybot run` uses them
    if iterations:
        cfg.iterations = iterations
    # training stops at the limit, leaving time to load, evaluate and write within the budget
    main = reconstruct(capture, tmp / "with_alpha", cfg, progress=progress,
                       time_limit_s=train_limit_s)
    figures = {"with_alpha_loss": _summary(main)}
    models = {"with alpha loss": tmp / "with_alpha" / "splats.ply"}
    truth = true_plant(station_cfg, plant)
    final = read_ply(models["with alpha loss"])
    unpruned = load_checkpoint(tmp / "with_alpha" / "checkpoints" / "final.pt")[0]
    figures["centre_to_surface"] = {
        "final": surface_distance(final.means.numpy(), final.opacities.numpy(), truth),
        "before_unseen_pruning": surface_distance(unpruned.means.numpy(),
                                                  unpruned.opacities.numpy(), truth)}
    if ablation:
        cfg0 = TrainConfig(**{**asdict(cfg), "strategy": cfg.strategy, "alpha_weight": 0.0})
        abl = reconstruct(capture, tmp / "without_alpha", cfg0, progress=progress,
                          time_limit_s=train_limit_s)
        figures["without_alpha_loss"] = _summary(abl)
        fm1, fm0 = main["heldout"]["floater_mass"], abl["heldout"]["floater_mass"]
        figures["floater_mass_ratio"] = fm1 / fm0 if fm0 > 0 else None
        models["without alpha loss"] = tmp / "without_alpha" / "splats.ply"
    views = load_views(capture, cfg.downscale)
    train_v, test_v = split_views(views, cfg.holdout_every)
    if figure and ablation:  # the picture is the ablation's: with | without the alpha loss
        side_by_side(test_v, {k: read_ply(p) for k, p in models.items()}, cfg.sh_degree,
                     figure, index=1, rasterize_mode=cfg.rasterize_mode)
        figures["figure"] = str(figure)
        figures["figure_bytes"] = figure.stat().st_size
    figures["rasterizer"] = time_rasterizer(train_v)
    w = figures["with_alpha_loss"]
    figures["targets"] = {"psnr_in_mask": PSNR_TARGET, "alpha_iou": IOU_TARGET,
                          "wall_seconds": WALL_TARGET_S,
                          "floater_mass_ratio": FLOATER_RATIO_TARGET}
    figures["pass"] = {"psnr": w["psnr_in_mask"] >= PSNR_TARGET,
                       "alpha_iou": w["alpha_iou"] >= IOU_TARGET,
                       "wall": w["wall_seconds"] <= WALL_TARGET_S}
    if ablation and figures["floater_mass_ratio"] is not None:
        figures["pass"]["floater_ratio"] = figures["floater_mass_ratio"] <= FLOATER_RATIO_TARGET
    res, res0 = main["resolution"], main["start_resolution"]
    settings = {"plant": plant, "capture": str(capture), "views": len(views),
                "train_views": len(train_v), "heldout_views": len(test_v),
                "resolution": res, "start_resolution": res0,
                "capture_resolution": [views[0].width * cfg.downscale,
                                       views[0].height * cfg.downscale],
                "scored_at": f"{res[0]}×{res[1]}" + (
                    " (the capture's own resolution: truth is the binary mask)"
                    if res == [views[0].width * cfg.downscale, views[0].height * cfg.downscale]
                    else ""),
                "torch_threads": cfg.threads, "cpu_kernel": resolve_kernel("auto"),
                "config": asdict(cfg),
                "train_time_limit_s": train_limit_s,
                "iou_definition": "alpha > 0.5 vs mask coverage > 0.5 at the scored resolution "
                                  "(coverage: the undistorted binary mask area-averaged to it; "
                                  "at the capture's own resolution it is the binary mask); "
                                  "pixels of detected ArUco prints are left out",
                "note": _load_note(figures["with_alpha_loss"], cfg.threads)}
    r = figures["rasterizer"]
    c2s = figures["centre_to_surface"]
    sched = (f"{res0[0]}×{res0[1]} to step {main['fine_from'] - 1}, then {res[0]}×{res[1]}"
             if "fine_from" in main else f"{res[0]}×{res[1]}")
    rows = [
        ("capture", f"{plant}: {len(views)} views at {views[0].width * cfg.downscale}×"
                    f"{views[0].height * cfg.downscale}, {len(test_v)} held out"),
        ("trained at", sched + f", rasterize mode {cfg.rasterize_mode}"),
        ("iterations / Gaussians", f"{w['iterations']} / {w['gaussians']}"
                                   f" ({main.get('unseen_pruned', 0)} unseen pruned)"),
        ("wall time", f"{w['wall_seconds']:.0f} s (target ≤ {WALL_TARGET_S:.0f} s; "
                      f"{w['cpu_seconds']:.0f} s of CPU; {_load_note(w, cfg.threads)})"),
        ("held-out PSNR in mask", f"{w['psnr_in_mask']:.2f} dB at {res[0]}×{res[1]} "
                                  f"(target ≥ {PSNR_TARGET})"),
        ("held-out SSIM in mask", f"{w['ssim_in_mask']:.3f}"),
        ("held-out alpha IoU", f"{w['alpha_iou']:.4f} at {res[0]}×{res[1]} (worst view "
                               f"{w['alpha_iou_min']:.4f}; target ≥ {IOU_TARGET})"),
    ]
    if w.get("native"):
        n = w["native"]
        rows.append(("held-out alpha IoU, capture res", f"{n['alpha_iou']:.4f} at "
                     f"{n['resolution'][0]}×{n['resolution'][1]} (binary mask)"))
    rows += [("floater mass with alpha loss", f"{w['floater_mass']:.4f}"),
             ("centres to true surface", f"median {c2s['final']['median_mm']:.1f} mm, p90 "
              f"{c2s['final']['p90_mm']:.1f} mm (before unseen pruning "
              f"{c2s['before_unseen_pruning']['median_mm']:.1f} / "
              f"{c2s['before_unseen_pruning']['p90_mm']:.1f} mm)")]
    if ablation:
        a = figures["without_alpha_loss"]
        ratio = figures["floater_mass_ratio"]
        rows += [("floater mass without", f"{a['floater_mass']:.4f}  (ratio "
                  f"{ratio:.3f}, target ≤ 0.333)" if ratio is not None else "0"),
                 ("without: PSNR / IoU", f"{a['psnr_in_mask']:.2f} dB / {a['alpha_iou']:.4f}")]
    rows += [("50k Gaussians fwd+bwd", f"{1000 * r['ours_forward_backward_s']:.0f} ms "
              f"({r['pairs']} pixel–Gaussian pairs)"),
             ("reference forward", f"{r['reference_forward_s_scaled']:.0f} s (timed on "
              f"{r['reference_pixels_timed']} px, scaled)"),
             ("speed-up", f"{r['speedup']:.0f}×")]
    print(format_table(rows, "bench reconstruction"))
    return write_json(json_path, "reconstruction", settings, figures)


def _summary(m: dict) -> dict:
    h = m["heldout"]
    keys = ("psnr_in_mask", "psnr_in_mask_pooled", "ssim_in_mask", "alpha_iou",
            "alpha_iou_min", "alpha_outside_mask", "floater_mass", "floater_count")
    out = {k: h[k] for k in keys}
    if "native" in h:
        out["native"] = h["native"]
    out.update({k: m[k] for k in ("wall_seconds", "cpu_seconds", "init_seconds",
                                  "train_seconds", "iterations", "gaussians", "resolution")})
    out["unseen_pruned"] = m.get("unseen_pruned", 0)
    return out


def _load_note(run: dict, threads: int) -> str:
    """Whether the wall time was the machine's own: a run that got less CPU than its threads
    could use (by more than 15 %) shared the machine with other jobs."""
    if run["cpu_seconds"] < 0.85 * max(threads, 1) * run["wall_seconds"]:
        return "CPU shared with other jobs during the run: the wall time is pessimistic"
    return "the run had its CPU to itself"


def register(benchsub, load_station_cfg) -> None:
    b = benchsub.add_parser("reconstruction", help="splats from the simulated pepper-1 scan: "
                            "held-out PSNR/IoU, alpha-loss ablation, rasterizer speed")
    b.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    b.add_argument("--station", type=Path, default=None)
    b.add_argument("--plant", default="pepper-1")
    b.add_argument("--capture", type=Path, default=None,
                   help="use this capture instead of rendering one")
    b.add_argument("--iterations", type=int, default=None)
    b.add_argument("--figure", type=Path, default=Path("docs/reconstruction-alpha-ablation.png"))
    b.add_argument("--no-ablation", action="store_true")
    b.add_argument("--time-limit", type=float, default=WALL_TARGET_S - 40,
                   help="stop each training after this many seconds of wall time (0: never; "
                        "for a machine shared with other jobs, where wall time is not the "
                        "measure); default leaves 40 s of the 600 s budget for the rest")
    b.set_defaults(func=lambda a: _main(a, load_station_cfg))


def _main(args, load_station_cfg) -> int:
    run(load_station_cfg(args.station), plant=args.plant, capture=args.capture,
        iterations=args.iterations, json_path=args.json, figure=args.figure,
        ablation=not args.no_ablation, train_limit_s=args.time_limit or None)
    if args.json:
        print(f"figures written to {args.json}")
    return 0
