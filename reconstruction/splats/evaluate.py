"""Scores of a splat model on held-out views: in-mask PSNR and SSIM, alpha IoU with the mask,
and floaters (opacity whose Gaussians sit outside the masks' visual hull)."""

from __future__ import annotations

import numpy as np
import torch

from reconstruction.splats.hull import carve
from reconstruction.splats.losses import masked_psnr, ssim_map
from reconstruction.splats.model import Splats
from reconstruction.splats.render import DEFAULT_EPS2D, DEFAULT_RASTERIZE_MODE, render_view

FLOATER_TOLERANCE = 0.05  # share of views that may see background at a non-floater


def floater_mass(model: Splats, hull_views, dilate_px: int = 1,
                 tolerance: float = FLOATER_TOLERANCE) -> dict:
    """Share (and sum) of opacity carried by Gaussians whose centres lie outside the hull.

    Outside means: more than ``tolerance`` of the views see background there (1-px dilated
    masks), so plant parts hidden by the turntable in a few views are not floaters.
    """
    tol = int(tolerance * len(hull_views))
    outside = ~carve(model.means.numpy(), hull_views, dilate_px=dilate_px, tolerance=tol)
    op = model.opacities.numpy()
    total = float(op.sum())
    return {"floater_mass": float(op[outside].sum()) / max(total, 1e-12),
            "floater_opacity_sum": float(op[outside].sum()),
            "floater_count": int(outside.sum()), "opacity_sum": total,
            "floater_view_tolerance": tol}


def score_view(model: Splats, v, sh_degree: int, backend: str = "cpu",
               eps2d: float = DEFAULT_EPS2D,
               rasterize_mode: str = DEFAULT_RASTERIZE_MODE) -> dict:
    with torch.no_grad():
        rgb, alpha, _ = render_view(model.tensors(), v.viewmat, v.K, v.width, v.height,
                                    sh_degree=sh_degree, background=torch.zeros(3),
                                    backend=backend, eps2d=eps2d,
                                    rasterize_mode=rasterize_mode)
    rgb, a = rgb.cpu().clamp(0, 1), alpha[..., 0].cpu()
    ins = v.inside
    mse = float(((rgb[ins] - v.image[ins]) ** 2).mean())
    ys, xs = torch.nonzero(ins, as_tuple=True)
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    m = ins[y0:y1, x0:x1, None].float()  # both images blanked outside the mask
    sm = ssim_map(rgb[y0:y1, x0:x1] * m, v.image[y0:y1, x0:x1] * m)
    pred, true = a > 0.5, v.coverage > 0.5
    iou_all = float((pred & true).sum()) / max(float((pred | true).sum()), 1)
    pred, true = pred & ~v.unknown, true & ~v.unknown  # ArUco markers: plant unknown there
    inter, union = float((pred & true).sum()), float((pred | true).sum())
    out_alpha = float((a * (v.coverage == 0)).sum()) / max(float(a.sum()), 1e-12)
    return {"view": v.name, "psnr": masked_psnr(rgb, v.image, ins), "mse": mse,
            "ssim": float(sm[ins[y0:y1, x0:x1]].mean()), "alpha_iou": inter / max(union, 1),
            "alpha_iou_all_pixels": iou_all, "unknown_pixels": int(v.unknown.sum()),
            "alpha_outside_mask": out_alpha, "rgb": rgb, "alpha": a}


def evaluate(model: Splats, test_views, hull_views, *, sh_degree: int,
             backend: str = "cpu", eps2d: float = DEFAULT_EPS2D,
             rasterize_mode: str = DEFAULT_RASTERIZE_MODE) -> dict:
    """Mean scores over ``test_views``; floaters against the hull of ``hull_views`` (None:
    not scored)."""
    if not test_views:
        raise ValueError("no held-out views to evaluate")
    per = [score_view(model, v, sh_degree, backend, eps2d, rasterize_mode) for v in test_views]
    mse = float(np.mean([p["mse"] for p in per]))
    out = {
        "psnr_in_mask": float(np.mean([p["psnr"] for p in per])),
        "psnr_in_mask_pooled": float(-10 * np.log10(mse)) if mse > 0 else float("inf"),
        "ssim_in_mask": float(np.mean([p["ssim"] for p in per])),
        "alpha_iou": float(np.mean([p["alpha_iou"] for p in per])),
        "alpha_iou_min": float(np.min([p["alpha_iou"] for p in per])),
        "alpha_iou_all_pixels": float(np.mean([p["alpha_iou_all_pixels"] for p in per])),
        "alpha_outside_mask": float(np.mean([p["alpha_outside_mask"] for p in per])),
        "views": len(per),
        "per_view": [{k: (round(v, 5) if isinstance(v, float) else v) for k, v in p.items()
                      if k not in ("rgb", "alpha")} for p in per],
    }
    if hull_views is not None:
        out.update(floater_mass(model, hull_views))
    return out
