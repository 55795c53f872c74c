"""The same compositing as :mod:`raster_cpu`, as compiled loops (numba): no pair list at all.

Gaussians come depth-sorted, so walking them in that order and blending each into the pixels
of its ellipse visits every pixel's splats front to back: per-pixel transmittance is the only
state (``T ← T·(1-α)``), and there is nothing to sort, gather or store per pair. The backward
pass walks them again in the same order: each pixel's ``S = Σ_k w_k ∂L/∂w_k`` is the upstream
gradient dotted with the forward output (it is linear in the pairs' features), and with the
running prefix of that sum, ``Σ_{k>i} w_k ∂L/∂w_k = S − prefix`` for each pair (float64, like
the torch version's cumulative sums; no division by ``1-α`` that an opaque pixel's
underflowing transmittance would break). Same pairs (``opacity·G ≥ 1/255`` inside the
projected ellipse's box), same α clamp, same maths, so it matches the torch compositor to
rounding (tested) and is several times faster (figures in raster_cpu's docstring).

Rows are dealt to torch's intra-op thread count of workers round-robin (row ``y`` to worker
``y mod threads``), each a Python thread running the GIL-free kernel: a worker owns its
pixels, so the forward pass needs no locks, and the backward pass sums one gradient buffer
per worker.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from numba import njit

from reconstruction.splats.project import ALPHA_MAX


@njit(cache=True, inline="always")
def _box(mx, my, ex, ey, width, height):
    x0 = min(max(math.ceil(mx - ex), 0), width - 1)
    x1 = min(max(math.floor(mx + ex), 0), width - 1)
    y0 = min(max(math.ceil(my - ey), 0), height - 1)
    y1 = min(max(math.floor(my + ey), 0), height - 1)
    return int(x0), int(x1), int(y0), int(y1)


@njit(cache=True, nogil=True)
def _forward(g, ext, width, height, t, nthreads, out, counts):
    """Worker ``t``'s rows. g [M, 6+D+1] rows (mx, my, a, b, c, o, colour…, z); out [H·W, D+2]
    zeroed."""
    M, F = g.shape
    D = F - 7
    trans = np.ones(width * ((height - t + nthreads - 1) // nthreads))
    n = 0
    for i in range(M):
        mx, my, a, b, c, o = g[i, 0], g[i, 1], g[i, 2], g[i, 3], g[i, 4], g[i, 5]
        if o * 255.0 <= 0.0:
            continue
        qm = 2.0 * math.log(o * 255.0)
        x0, x1, y0, y1 = _box(mx, my, ext[i, 0], ext[i, 1], width, height)
        ys = y0 + (t - y0) % nthreads
        for y in range(ys, y1 + 1, nthreads):
            fy = y - my
            row = (y // nthreads) * width
            for x in range(x0, x1 + 1):
                fx = x - mx
                q = a * fx * fx + 2.0 * b * fx * fy + c * fy * fy
                if q > qm:
                    continue
                alpha = min(o * math.exp(-0.5 * q), ALPHA_MAX)
                tr = trans[row + x]
                w = alpha * tr
                p = y * width + x
                for d in range(D):
                    out[p, d] += w * g[i, 6 + d]
                out[p, D] += w
                out[p, D + 1] += w * g[i, 6 + D]
                trans[row + x] = tr * (1.0 - alpha)
                n += 1
    counts[t] = n


@njit(cache=True, nogil=True)
def _backward(g, ext, width, height, t, nthreads, g_out, total, grad):
    """Worker ``t``'s rows. g_out [H·W, D+2]; total [H·W] = Σ_k w_k ∂L/∂w_k per pixel;
    grad [threads, M, 7+D] zeroed: (mx, my, a, b, c, o, colour…, z)."""
    M, F = g.shape
    D = F - 7
    npx = width * ((height - t + nthreads - 1) // nthreads)
    trans = np.ones(npx)
    prefix = np.zeros(npx)  # Σ_{k≤i} w_k ∂L/∂w_k so far
    for i in range(M):
        mx, my, a, b, c, o = g[i, 0], g[i, 1], g[i, 2], g[i, 3], g[i, 4], g[i, 5]
        if o * 255.0 <= 0.0:
            continue
        qm = 2.0 * math.log(o * 255.0)
        z = g[i, 6 + D]
        x0, x1, y0, y1 = _box(mx, my, ext[i, 0], ext[i, 1], width, height)
        ys = y0 + (t - y0) % nthreads
        for y in range(ys, y1 + 1, nthreads):
            fy = y - my
            row = (y // nthreads) * width
            for x in range(x0, x1 + 1):
                fx = x - mx
                q = a * fx * fx + 2.0 * b * fx * fy + c * fy * fy
                if q > qm:
                    continue
                G = math.exp(-0.5 * q)
                raw = o * G
                alpha = min(raw, ALPHA_MAX)
                k = row + x
                tr = trans[k]
                trans[k] = tr * (1.0 - alpha)
                w = alpha * tr
                p = y * width + x
                gw = g_out[p, D] + g_out[p, D + 1] * z
                for d in range(D):
                    gw += g_out[p, d] * g[i, 6 + d]
                prefix[k] += w * gw
                if raw > ALPHA_MAX:
                    d_alpha = 0.0
                else:
                    d_alpha = tr * gw - (total[p] - prefix[k]) / (1.0 - alpha)
                d_q = -0.5 * alpha * d_alpha
                grad[t, i, 0] -= d_q * 2.0 * (a * fx + b * fy)
                grad[t, i, 1] -= d_q * 2.0 * (b * fx + c * fy)
                grad[t, i, 2] += d_q * fx * fx
                grad[t, i, 3] += d_q * 2.0 * fx * fy
                grad[t, i, 4] += d_q * fy * fy
                grad[t, i, 5] += G * d_alpha
                for d in range(D):
                    grad[t, i, 6 + d] += w * g_out[p, d]
                grad[t, i, 6 + D] += w * g_out[p, D + 1]


def _run(fn, nthreads, *args) -> None:
    """``fn(*args[:4], t, nthreads, *args[4:])`` for each worker t, on Python threads (the
    kernels release the GIL; numba's own thread pool would spin against torch's)."""
    head, tail = args[:4], args[4:]
    if nthreads == 1:
        fn(*head, 0, 1, *tail)
        return
    with ThreadPoolExecutor(nthreads) as ex:
        list(ex.map(lambda t: fn(*head, t, nthreads, *tail), range(nthreads)))


class CompositeNumba(torch.autograd.Function):
    """As :class:`raster_cpu._Composite` (per-pixel colour, accumulated alpha and depth,
    [n_pixels, D+2]) from depth-sorted per-Gaussian tensors and their box extents."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, extents, width, height, info):
        g = torch.cat([means2d, conics, opacities[:, None], colors, depths[:, None]], 1)
        g = g.detach().double().contiguous().numpy()
        ext = extents.detach().double().contiguous().numpy()
        nt = max(1, torch.get_num_threads())
        out = np.zeros((width * height, colors.shape[1] + 2))
        counts = np.zeros(nt, np.int64)
        _run(_forward, nt, g, ext, width, height, out, counts)
        ctx.g, ctx.ext, ctx.out, ctx.size, ctx.nt = g, ext, out, (width, height), nt
        ctx.dtype = means2d.dtype
        info["n_pairs"] = int(counts.sum())
        return torch.from_numpy(out).to(means2d.dtype)

    @staticmethod
    def backward(ctx, g_out):
        g, ext, (width, height), nt = ctx.g, ctx.ext, ctx.size, ctx.nt
        g_out = g_out.detach().double().contiguous().numpy()
        # Σ_k w_k ∂L/∂w_k is linear in each pair's features, so it is g_out · the forward output
        total = np.einsum("pf,pf->p", g_out, ctx.out)
        grad = np.zeros((nt, g.shape[0], g.shape[1]))
        _run(_backward, nt, g, ext, width, height, g_out, total, grad)
        gr = torch.from_numpy(grad.sum(0)).to(ctx.dtype)
        D = g.shape[1] - 7
        return (gr[:, 0:2], gr[:, 2:5], gr[:, 5], gr[:, 6:6 + D], gr[:, 6 + D],
                None, None, None, None)
