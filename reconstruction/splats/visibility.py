"""How much each Gaussian is seen: its total blending weight over a set of views, and pruning
of the unseen.

The visual-hull initialisation fills the inside of the opaque pot and of thick stems with
Gaussians that no camera ever sees: they keep their opacity, never get a gradient, and sit
centimetres from the true surface, which misleads anything that reads the splats as geometry
(the twin). A Gaussian's blending weight ``w = α·T`` summed over all pixels of all training
views says how much it shows; below about one pixel's worth in total it can go without
changing any training image by more than that.

The sum is computed backend-agnostically as a gradient: rendering every Gaussian with the
scalar colour ``c_i = 1`` gives ``image = Σ_i w_i c_i`` per pixel, so ``∂ Σ_pixels image /
∂ c_i = Σ_pixels w_i`` — one forward and backward per view, on our rasterizer or on gsplat.
"""

from __future__ import annotations

import torch

from reconstruction.splats.model import Splats
from reconstruction.splats.rasterize import rasterization


def blend_weights(model: Splats | dict, views, *, backend: str = "cpu", eps2d: float = 0.3,
                  rasterize_mode: str = "classic") -> torch.Tensor:
    """Σ over ``views`` and their pixels of each Gaussian's blending weight, [N] (CPU)."""
    p = model if isinstance(model, dict) else model.tensors()
    dev = p["means"].device
    with torch.no_grad():
        means, quats = p["means"].detach(), p["quats"].detach()
        scales = torch.exp(p["log_scales"].detach())
        opac = torch.sigmoid(p["logit_opacities"].detach())
    total = torch.zeros(len(means), dtype=torch.float64)
    for v in views:
        ones = torch.ones(len(means), 1, device=dev, dtype=means.dtype, requires_grad=True)
        img, _, _ = rasterization(means, quats, scales, opac, ones, v.viewmat.to(dev)[None],
                                  v.K.to(dev)[None], v.width, v.height, eps2d=eps2d,
                                  rasterize_mode=rasterize_mode, backend=backend)
        (g,) = torch.autograd.grad(img.sum(), ones)
        total += g[:, 0].detach().cpu().double()
    return total


def prune_unseen(model: Splats, views, min_weight: float, **render) -> tuple[Splats, dict]:
    """Drop Gaussians whose total blending weight over ``views`` is below ``min_weight``
    (pixels); returns the kept model and counts."""
    w = blend_weights(model, views, **render)
    keep = w >= min_weight
    kept = Splats(**{k: v[keep].clone() for k, v in model.tensors().items()})
    return kept, {"unseen_pruned": int((~keep).sum()), "unseen_kept": int(keep.sum()),
                  "unseen_min_weight": float(min_weight)}
