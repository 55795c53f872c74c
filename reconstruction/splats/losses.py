"""Image losses and scores: masked L1, SSIM (11×11 Gaussian window, σ 1.5), PSNR."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _window(dtype, size=11, sigma=1.5):
    x = torch.arange(size, dtype=dtype) - size // 2
    g = torch.exp(-(x * x) / (2 * sigma * sigma))
    g = g / g.sum()
    return (g[:, None] * g[None, :]).expand(3, 1, size, size).contiguous()


def ssim_map(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM [H, W] of two [H, W, 3] images in [0, 1] (mean over channels)."""
    x, y = a.permute(2, 0, 1)[None], b.permute(2, 0, 1)[None]
    w = _window(a.dtype)
    pad = w.shape[-1] // 2

    def blur(t):
        return F.conv2d(F.pad(t, [pad] * 4, mode="replicate"), w, groups=3)

    mx, my = blur(x), blur(y)
    sxx = blur(x * x) - mx * mx
    syy = blur(y * y) - my * my
    sxy = blur(x * y) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s[0].mean(0)


def masked_l1(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    n = mask.sum().clamp_min(1)
    return ((a - b).abs().sum(-1) * mask).sum() / (3 * n)


def masked_psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR (dB, peak 1) over the pixels where ``mask``."""
    m = mask.bool()
    if not bool(m.any()):
        raise ValueError("PSNR over an empty mask")
    mse = float(((a[m] - b[m]) ** 2).mean())
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)
