"""Train splats from a capture: L1 + 0.2·(1−SSIM) inside the mask, the paper's alpha loss
(L1 between mask coverage and accumulated alpha, everywhere), a random background per step,
densification after gsplat's default strategy, SH up to a set degree, visual-hull init,
per-parameter Adam learning rates, a fixed seed, checkpoints and a progress bar.

:func:`reconstruct` is the station's entry point: capture directory in, ``splats.ply`` and
``metrics.json`` out.
"""

from __future__ import annotations

import json
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from reconstruction.splats.data import View, load_view_pyramid, split_views
from reconstruction.splats.hull import point_colours, visual_hull
from reconstruction.splats.losses import masked_l1, masked_psnr, ssim_map
from reconstruction.splats.model import PARAM_NAMES, Splats, init_splats
from reconstruction.splats.rasterize import RASTERIZE_MODES, resolve_backend
from reconstruction.splats.render import DEFAULT_EPS2D, DEFAULT_RASTERIZE_MODE, render_view
from reconstruction.splats.strategy import DefaultStrategy, StrategyConfig
from reconstruction.splats.visibility import prune_unseen


@dataclass
class TrainConfig:
    iterations: int = 1500
    # train at 1/downscale of the capture resolution. 1: the capture's own (pepper-1 640×360,
    # 1500 its: held-out alpha IoU 0.958 with the alpha weight and eps2d below; at 320×180 the
    # silhouettes of 1-px blades cannot be matched to the half pixel the IoU asks for, 0.914)
    downscale: int = 1
    sh_degree: int = 1
    sh_degree_every: int = 500  # raise the active SH degree every this many steps
    ssim_weight: float = 0.2
    # weight of the alpha loss (a mean over the whole image, where the plant fills ~5 %);
    # 0 disables it (the ablation). 50 rather than 20 against the one-sided fringe of false-
    # positive alpha along leaf edges (pepper-1, 640×360, eps2d 0.1: held-out IoU 0.958 vs
    # 0.955, in-mask PSNR 31.4 vs 32.2 dB — a margin on the IoU target for 0.7 dB)
    alpha_weight: float = 50.0
    random_background: bool = True
    # screen-space blur (px²) added to every splat, as gsplat's eps2d (render.DEFAULT_EPS2D)
    eps2d: float = DEFAULT_EPS2D
    # "antialiased": the blur keeps each splat's integrated opacity (gsplat's mode of that name);
    # "classic" lets it fatten thin leaves (held-out alpha IoU 0.869 vs 0.913, see render.py)
    rasterize_mode: str = DEFAULT_RASTERIZE_MODE
    # coarse-to-fine: from step fine_from on, train on views at 1/fine_downscale (0: never)
    fine_downscale: int = 0
    fine_from: int = 0
    # drop Gaussians whose blending weight summed over all training views is below this many
    # pixels once training ends (never-seen ones inside the pot, from the hull); 0: keep all
    prune_unseen_weight: float = 1.0
    init_gaussians: int = 10_000
    init_opacity: float = 0.1
    hull_voxel: float = 0.003  # m
    lr_means: float = 1.6e-4  # × scene scale, decays exponentially to lr_means_final
    lr_means_final: float = 1.6e-6
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_opacities: float = 5e-2
    lr_sh0: float = 2.5e-3
    lr_shN: float = 2.5e-3 / 20
    seed: int = 0
    backend: str = "auto"
    holdout_every: int = 8
    # torch threads: 1 by default because on a shared 2-core machine a second intra-op
    # thread waits on a busy core (measured 3-10× slower per step than one thread); 0 = torch's
    threads: int = 1
    checkpoint_every: int = 0  # 0: only the final checkpoint
    strategy: StrategyConfig = field(default_factory=StrategyConfig)

    def __post_init__(self):
        if self.rasterize_mode not in RASTERIZE_MODES:
            raise ValueError(f"rasterize_mode must be one of {', '.join(RASTERIZE_MODES)}, "
                             f"got {self.rasterize_mode!r}")
        if self.fine_downscale < 0 or int(self.fine_downscale) != self.fine_downscale:
            raise ValueError(f"fine_downscale must be 0 (off) or a positive integer, got "
                             f"{self.fine_downscale}")

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        strat = StrategyConfig(**d.pop("strategy", {}))
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown training option(s): {', '.join(sorted(unknown))}")
        return cls(**d, strategy=strat)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def scene_scale(views: list[View]) -> float:
    """1.1 × the largest camera distance from the cameras' centroid (gsplat's rule)."""
    c = np.array([v.centre for v in views])
    return 1.1 * float(np.linalg.norm(c - c.mean(0), axis=1).max())


def init_from_hull(views: list[View], cfg: TrainConfig) -> tuple[Splats, np.ndarray]:
    """Splats at a random subset of the visual hull's voxels, coloured from the images."""
    pts = visual_hull(views, voxel=cfg.hull_voxel, coarse=4 * cfg.hull_voxel)
    rng = np.random.default_rng(cfg.seed)
    if len(pts) > cfg.init_gaussians:
        pts = pts[rng.choice(len(pts), cfg.init_gaussians, replace=False)]
    pts = pts + rng.uniform(-0.5, 0.5, pts.shape) * cfg.hull_voxel
    spacing = neighbour_spacing(pts)
    s = init_splats(torch.tensor(pts), torch.tensor(point_colours(pts, views)), spacing,
                    cfg.sh_degree, cfg.init_opacity)
    return s, pts


def neighbour_spacing(pts: np.ndarray, k: int = 3, chunk: int = 2048) -> float:
    """RMS distance of points to their ``k`` nearest neighbours (3DGS's initial scale)."""
    p = torch.as_tensor(pts, dtype=torch.float64)
    d2 = [torch.cdist(p[i:i + chunk], p).topk(k + 1, largest=False).values[:, 1:] ** 2
          for i in range(0, len(p), chunk)]
    return float(torch.cat(d2).mean().sqrt())


def _crop(v: View, margin: int = 8) -> tuple[slice, slice]:
    ys, xs = torch.nonzero(v.coverage > 0, as_tuple=True)
    if len(ys) == 0:
        return slice(0, v.height), slice(0, v.width)
    return (slice(max(0, int(ys.min()) - margin), min(v.height, int(ys.max()) + margin + 1)),
            slice(max(0, int(xs.min()) - margin), min(v.width, int(xs.max()) + margin + 1)))


def _optimizers(params: dict, cfg: TrainConfig, scale: float) -> dict:
    lrs = {"means": cfg.lr_means * scale, "quats": cfg.lr_quats, "log_scales": cfg.lr_scales,
           "logit_opacities": cfg.lr_opacities, "sh0": cfg.lr_sh0, "shN": cfg.lr_shN}
    return {k: torch.optim.Adam([params[k]], lr=lrs[k], eps=1e-15) for k in PARAM_NAMES}


def loss_terms(rgb, alpha, v: View, crop, cfg: TrainConfig) -> dict:
    ys, xs = crop
    inside = v.inside.to(rgb.device)
    gt = v.image.to(rgb.device)
    l1 = masked_l1(rgb, gt, inside)
    terms = {"l1": l1}
    total = (1 - cfg.ssim_weight) * l1
    if cfg.ssim_weight > 0:
        m = inside[ys, xs].float()
        sm = ssim_map(rgb[ys, xs] * m[..., None], gt[ys, xs] * m[..., None])
        ssim = (sm * m).sum() / m.sum().clamp_min(1)
        terms["ssim"] = ssim
        total = total + cfg.ssim_weight * (1 - ssim)
    if cfg.alpha_weight > 0:
        known = (~v.unknown).to(rgb.device)  # no alpha target inside ArUco markers
        a = ((alpha[..., 0] - v.coverage.to(rgb.device)).abs() * known).mean()
        terms["alpha"] = a
        total = total + cfg.alpha_weight * a
    terms["loss"] = total
    return terms


def train(views: list[View], cfg: TrainConfig, *, init: Splats | None = None,
          progress: bool = True, checkpoint_dir: Path | None = None,
          time_limit_s: float | None = None, fine_views: list[View] | None = None
          ) -> tuple[Splats, dict]:
    """Optimise splats on ``views``; returns the model and a training log.

    ``fine_views`` (the same views at a higher resolution) replace ``views`` from step
    ``cfg.fine_from`` on.
    """
    if not views:
        raise ValueError("no training views")
    if fine_views is not None and len(fine_views) != len(views):
        raise ValueError(f"{len(fine_views)} fine views for {len(views)} views")
    seed_everything(cfg.seed)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    backend = resolve_backend(cfg.backend)
    device = torch.device("cuda" if backend == "gsplat" else "cpu")
    t0 = time.perf_counter()
    if init is None:
        init, _ = init_from_hull(views, cfg)
    t_init = time.perf_counter() - t0
    scale = scene_scale(views)
    params = {k: v.detach().clone().to(device).requires_grad_(True)
              for k, v in init.tensors().items()}
    opts = _optimizers(params, cfg, scale)
    strategy = DefaultStrategy(cfg.strategy, scale)
    crops = [_crop(v) for v in views]
    prune_views = views  # the weight threshold is in pixels of the starting resolution
    decay = (cfg.lr_means_final / cfg.lr_means) ** (1.0 / max(1, cfg.iterations))
    gen = torch.Generator().manual_seed(cfg.seed)
    order: list[int] = []
    log = {"init_seconds": t_init, "init_gaussians": len(init), "scene_scale": scale,
           "steps": []}
    bar = tqdm(range(1, cfg.iterations + 1), desc="splats", disable=not progress,
               unit="it", mininterval=1.0)
    t_train = time.perf_counter()
    step = 0
    for step in bar:
        if fine_views is not None and step == max(1, cfg.fine_from):
            views, crops = fine_views, [_crop(v) for v in fine_views]
            log["fine_from"] = step
        if not order:
            order = torch.randperm(len(views), generator=gen).tolist()
        i = order.pop()
        v = views[i]
        deg = min(cfg.sh_degree, (step - 1) // max(1, cfg.sh_degree_every))
        bg = torch.rand(3, generator=gen) if cfg.random_background else torch.zeros(3)
        rgb, alpha, meta = render_view(params, v.viewmat, v.K, v.width, v.height,
                                       sh_degree=deg, background=bg, backend=backend,
                                       eps2d=cfg.eps2d, rasterize_mode=cfg.rasterize_mode)
        terms = loss_terms(rgb, alpha, v, crops[i], cfg)
        terms["loss"].backward()
        strategy.after_backward(params, meta)
        for opt in opts.values():
            opt.step()
            opt.zero_grad(set_to_none=True)
        for g in opts["means"].param_groups:
            g["lr"] *= decay
        changed = strategy.step(step, params, opts)
        if step % 10 == 0 or step == cfg.iterations:
            with torch.no_grad():
                psnr = masked_psnr(rgb.detach(), v.image.to(rgb.device), v.inside.to(rgb.device))
            rec = {"step": step, "loss": float(terms["loss"].detach()), "psnr": psnr,
                   "gaussians": len(params["means"]),
                   "seconds": time.perf_counter() - t_train}
            log["steps"].append(rec)
            bar.set_postfix(loss=f"{rec['loss']:.4f}", psnr=f"{psnr:.1f}",
                            n=rec["gaussians"], refresh=False)
        if changed and progress:
            bar.write(f"step {step}: {changed} → {len(params['means'])} Gaussians")
        if checkpoint_dir and cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
            save_checkpoint(checkpoint_dir / f"step_{step:06d}.pt", params, opts, step, cfg)
        if time_limit_s is not None and time.perf_counter() - t0 > time_limit_s:
            bar.write(f"time limit {time_limit_s:.0f} s reached at step {step}")
            break
    bar.close()
    log["train_seconds"] = time.perf_counter() - t_train
    log["iterations_done"] = step
    if checkpoint_dir:
        save_checkpoint(checkpoint_dir / "final.pt", params, opts, step, cfg)
    model = Splats(**{k: v.detach().cpu() for k, v in params.items()})
    if cfg.prune_unseen_weight > 0:
        t1 = time.perf_counter()
        model, counts = prune_unseen(model, prune_views, cfg.prune_unseen_weight, backend=backend,
                                     eps2d=cfg.eps2d, rasterize_mode=cfg.rasterize_mode)
        log.update(counts, unseen_seconds=time.perf_counter() - t1)
        if progress:
            tqdm.write(f"pruned {counts['unseen_pruned']} Gaussians seen less than "
                       f"{cfg.prune_unseen_weight:g} px in all → {len(model)}")
    return model, log


def save_checkpoint(path: Path, params, opts, step: int, cfg: TrainConfig) -> None:
    """Parameters, Adam moments, step, config and RNG state, for resuming or inspection."""
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"step": step, "params": {k: v.detach().cpu() for k, v in params.items()},
                "optimizers": {k: o.state_dict() for k, o in opts.items()},
                "config": asdict(cfg), "torch_rng": torch.get_rng_state()}, path)


def load_checkpoint(path: str | Path) -> tuple[Splats, dict]:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    return Splats(**ck["params"]), ck


def reconstruct(capture_dir: str | Path, out_dir: str | Path,
                config: TrainConfig | dict | None = None, *, progress: bool = True,
                overwrite: bool = False, time_limit_s: float | None = None) -> dict:
    """Capture directory → ``out_dir/splats.ply`` + ``metrics.json``; returns the metrics.

    Trains on all but every ``holdout_every``-th view and scores those. Refuses to replace an
    existing ``splats.ply`` unless ``overwrite``.
    """
    from reconstruction.splats.evaluate import evaluate
    from reconstruction.splats.ply import write_ply

    cfg = config if isinstance(config, TrainConfig) else TrainConfig.from_dict(config or {})
    out = Path(out_dir)
    ply = out / "splats.ply"
    if ply.exists() and not overwrite:
        raise FileExistsError(f"{ply} exists; refusing to overwrite it (choose another --out)")
    resolve_backend(cfg.backend)  # fail before any work when the backend cannot run
    t0, c0 = time.perf_counter(), time.process_time()
    fine = cfg.fine_downscale or cfg.downscale
    pyramid = load_view_pyramid(capture_dir, {cfg.downscale, fine, 1})
    views = pyramid[cfg.downscale]
    train_v, test_v = split_views(views, cfg.holdout_every)
    fine_train, fine_test = split_views(pyramid[fine], cfg.holdout_every)
    model, log = train(train_v, cfg, progress=progress, checkpoint_dir=out / "checkpoints",
                       time_limit_s=time_limit_s,
                       fine_views=fine_train if fine != cfg.downscale else None)
    render = {"sh_degree": cfg.sh_degree, "backend": resolve_backend(cfg.backend),
              "eps2d": cfg.eps2d, "rasterize_mode": cfg.rasterize_mode}
    # scored at the resolution trained last; the alpha IoU also at the capture's own
    metrics = evaluate(model, fine_test, fine_train, **render)
    if fine != 1:
        native = evaluate(model, split_views(pyramid[1], cfg.holdout_every)[1],
                          None, **render)
        metrics["native"] = {k: native[k] for k in ("alpha_iou", "alpha_iou_min",
                                                    "alpha_iou_all_pixels", "psnr_in_mask")}
        metrics["native"]["resolution"] = [pyramid[1][0].width, pyramid[1][0].height]
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_ply(ply, model, overwrite=overwrite)
    doc = {"capture": str(capture_dir), "splats": str(ply), "wall_seconds": wall,
           "cpu_seconds": time.process_time() - c0,
           "resolution": [fine_train[0].width, fine_train[0].height],
           "start_resolution": [views[0].width, views[0].height], "train_views": len(train_v),
           "heldout_views": len(test_v), "gaussians": len(model),
           "iterations": log["iterations_done"], "init_seconds": log["init_seconds"],
           "train_seconds": log["train_seconds"], "heldout": metrics,
           **{k: log[k] for k in ("unseen_pruned", "unseen_seconds", "fine_from") if k in log},
           "config": asdict(cfg), "log": log["steps"][-1] if log["steps"] else None}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    return doc


def metrics_beside(ply: str | Path) -> dict | None:
    """The ``metrics.json`` that :func:`reconstruct` wrote beside ``ply`` (None if there is
    none): what the model was trained with, for the code that reads the model later."""
    m = Path(ply).parent / "metrics.json"
    if not m.exists():
        return None
    try:
        doc = json.loads(m.read_text())
    except ValueError as e:
        raise ValueError(f"{m}: not a reconstruction metrics file ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{m}: not a reconstruction metrics file (not a JSON object)")
    return doc
