"""Render a splat model into a view (training, evaluation, or any camera from a PLY)."""

from __future__ import annotations

import torch

from reconstruction.splats.rasterize import rasterization

# how the trainer renders by default (TrainConfig.rasterize_mode), so that a PLY is viewed the
# way it was fitted: "antialiased" (measured on pepper-1 at 320×180, 1500 iterations: held-out
# alpha IoU 0.913 against 0.869 classic, in-mask PSNR 32.4 against 31.5 dB)
DEFAULT_RASTERIZE_MODE = "antialiased"
# the screen-space blur (px²) the trainer fits with by default (TrainConfig.eps2d): 0.1 rather
# than 3DGS's 0.3, which at 640×360 spreads every splat over σ ≈ 0.55 px and fattens the
# silhouettes of thin leaves (pepper-1, 1500 its at 640×360, alpha weight 50: held-out alpha
# IoU 0.958 with 0.1, 0.943 with 0.3; weight 20: 0.955 vs 0.940)
DEFAULT_EPS2D = 0.1


def render_view(params, viewmat: torch.Tensor, K: torch.Tensor, width: int, height: int, *,
                sh_degree: int, background: torch.Tensor | None = None,
                backend: str = "cpu", eps2d: float = DEFAULT_EPS2D,
                rasterize_mode: str = DEFAULT_RASTERIZE_MODE):
    """``params``: a dict of raw tensors (or a :class:`Splats`) → (rgb [H,W,3], alpha [H,W,1],
    meta)."""
    p = params if isinstance(params, dict) else params.tensors()
    dev = p["means"].device
    k = (sh_degree + 1) ** 2
    coeffs = torch.cat([p["sh0"], p["shN"][:, : k - 1]], 1)
    bg = None if background is None else background.to(dev)[None]
    rgb, alpha, meta = rasterization(
        p["means"], p["quats"], torch.exp(p["log_scales"]), torch.sigmoid(p["logit_opacities"]),
        coeffs, viewmat.to(dev)[None], K.to(dev)[None], width, height, sh_degree=sh_degree,
        backgrounds=bg, backend=backend, eps2d=eps2d,
        rasterize_mode=rasterize_mode)
    return rgb[0], alpha[0], meta
