"""Our CPU compositor: exact front-to-back alpha blending of projected Gaussians in pure torch.

Instead of tiles it builds the sparse list of (pixel, Gaussian) pairs that matter — every
pixel inside the ellipse where ``opacity·G ≥ 1/255`` — sorted by pixel and, within a pixel,
by depth (Gaussians are numbered in depth order first and the pixel sort is stable). Each
pixel's run is composited with a segmented scan: the transmittance before pair i is
``exp(Σ_{j<i} log(1-α_j))`` from one cumulative sum in float64 (so the long global sum does not
swamp the short per-pixel ones). Work is proportional to the contributing pairs, with no
per-tile cap and no early stop, so it equals the textbook sum. The backward pass is written
out by hand (:class:`_Composite`): autograd through the same ops spent most of its time
materialising zero gradients of per-pair slices (measured: 30k Gaussians at 320×180, 467k
pairs, forward+backward 2.5 s with autograd, 80 ms hand-written, one idle-ish machine).

When numba is installed, :func:`composite` hands the compositing to :mod:`raster_numba`
instead: the same maths as compiled loops over the depth-sorted Gaussians, with no pair list
(measured with 40k trained Gaussians on pepper-1, one thread, one training step including
loss and projection: 640×360, 2.8M pairs, 824 → 214 ms CPU; 320×180, 0.85M pairs,
243 → 114 ms). This module's pair list stays as the pure-torch fallback and as
:func:`pixel_pairs` for callers that want the pairs themselves.
"""

from __future__ import annotations

import importlib.util

import torch

from reconstruction.splats.project import ALPHA_MAX, Projected

KERNELS = ("auto", "numba", "torch")
DEFAULT_KERNEL = "auto"  # what composite() uses when not told


def resolve_kernel(name: str) -> str:
    """'auto' → the compiled loops of :mod:`raster_numba` when numba is installed, else the
    pure-torch pair list of this module."""
    if name not in KERNELS:
        raise ValueError(f"unknown CPU kernel {name!r}; choose one of {', '.join(KERNELS)}")
    have = importlib.util.find_spec("numba") is not None
    if name == "numba" and not have:
        raise ValueError("CPU kernel 'numba' needs the numba package (pip install numba)")
    return ("numba" if have else "torch") if name == "auto" else name


def pixel_pairs(pr: Projected, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(Gaussian index, flat pixel index) of every contributing pair, pixel-major, depth-minor.

    Gaussian indices refer to ``pr``'s order, which the caller has sorted by depth.
    """
    with torch.no_grad():
        m2, ext = pr.means2d.detach(), pr.extents
        x0 = torch.ceil(m2[:, 0] - ext[:, 0]).clamp(0, width - 1).to(torch.int64)
        x1 = torch.floor(m2[:, 0] + ext[:, 0]).clamp(0, width - 1).to(torch.int64)
        y0 = torch.ceil(m2[:, 1] - ext[:, 1]).clamp(0, height - 1).to(torch.int64)
        y1 = torch.floor(m2[:, 1] + ext[:, 1]).clamp(0, height - 1).to(torch.int64)
        bw = (x1 - x0 + 1).clamp_min(0)
        cnt = bw * (y1 - y0 + 1).clamp_min(0)
        gid = torch.repeat_interleave(torch.arange(len(cnt)), cnt)
        if len(gid) == 0:
            return gid, gid
        start = torch.cumsum(cnt, 0) - cnt
        local = torch.arange(len(gid)) - start[gid]
        bwg = bw[gid]
        dy = torch.div(local, bwg, rounding_mode="floor")
        px = x0[gid] + local - dy * bwg
        py = y0[gid] + dy
        # per-Gaussian rows gathered once: (mx, my, a, b, c, q_max)
        q_max = 2.0 * torch.log(pr.opacities.detach() * 255.0)
        rows = torch.stack([m2[:, 0], m2[:, 1], pr.conics[:, 0].detach(),
                            pr.conics[:, 1].detach(), pr.conics[:, 2].detach(), q_max])
        mx, my, a, b, c, qm = rows.index_select(1, gid).unbind(0)
        fx = px.to(m2.dtype) - mx
        fy = py.to(m2.dtype) - my
        keep = torch.nonzero((a * fx * fx + 2 * b * fx * fy + c * fy * fy) <= qm).squeeze(1)
        pix = (py * width + px).to(torch.int32).index_select(0, keep)
        pix, order = torch.sort(pix, stable=True)  # int32 sorts twice as fast as int64
        return gid.index_select(0, keep).index_select(0, order), pix.to(torch.int64)


def _segments(pix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For each pair of a pixel-sorted list: the index of its pixel's first and next-after-last
    pair."""
    _, counts = torch.unique_consecutive(pix, return_counts=True)
    ends = torch.cumsum(counts, 0)
    return torch.repeat_interleave(ends - counts, counts), torch.repeat_interleave(ends, counts)


def _zcumsum(x: torch.Tensor) -> torch.Tensor:
    """[0, x0, x0+x1, …] in float64."""
    out = torch.zeros(len(x) + 1, dtype=torch.float64)
    torch.cumsum(x.double(), 0, out=out[1:])
    return out


class _Composite(torch.autograd.Function):
    """Per pixel Σ_i w_i·(c_i, 1, z_i), w_i = α_i Π_{j<i}(1-α_j), α_i = min(.99, o_g e^{-q/2}).

    Inputs are per-Gaussian (depth-sorted) tensors and the pair list; the output is
    [n_pixels, D+2] (colour, accumulated alpha, accumulated depth).
    """

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, depths, gid, pix, width, n_pixels):
        D = colors.shape[1]
        rows = torch.cat([means2d.T, conics.T, opacities[None], colors.T, depths[None]], 0)
        g = rows.index_select(1, gid)  # [F, P], one contiguous row per feature
        mx, my, a, b, c, o = g[:6]
        col, z = g[6:6 + D], g[6 + D]
        dx = (pix % width).to(g.dtype) - mx
        dy = torch.div(pix, width, rounding_mode="floor").to(g.dtype) - my
        G = torch.exp(-0.5 * (a * dx * dx + 2 * b * dx * dy + c * dy * dy))
        raw = o * G
        alpha = raw.clamp_max(ALPHA_MAX)
        start, nxt = _segments(pix)
        cl = _zcumsum(torch.log1p(-alpha))
        trans = torch.exp(cl[:-1] - cl[start]).to(g.dtype)
        w = alpha * trans
        vals = torch.cat([w * col, w[None], (w * z)[None]], 0)  # [D+2, P]
        # accumulating along dim 1 (one contiguous row per channel) is ~2× faster than rows
        out = torch.zeros(D + 2, n_pixels, dtype=g.dtype).index_add_(1, pix, vals).T
        ctx.save_for_backward(gid, pix, dx, dy, G, alpha, trans, w, raw, g, start, nxt)
        ctx.D, ctx.M = D, len(means2d)
        return out

    @staticmethod
    def backward(ctx, g_out):
        gid, pix, dx, dy, G, alpha, trans, w, raw, g, start, nxt = ctx.saved_tensors
        D = ctx.D
        _, _, a, b, c, o = g[:6]
        col, z = g[6:6 + D], g[6 + D]
        gp = g_out.T.contiguous().index_select(1, pix)  # [D+2, P]
        g_c, g_a, g_z = gp[:D], gp[D], gp[D + 1]
        gw = (g_c * col).sum(0) + g_a + g_z * z  # dL/dw_i
        cw = _zcumsum(w * gw)
        after = (cw[nxt] - cw[1:]).to(w.dtype)  # Σ_{k>i, same pixel} w_k dL/dw_k
        d_alpha = trans * gw - after / (1.0 - alpha)
        d_alpha = torch.where(raw > ALPHA_MAX, torch.zeros_like(d_alpha), d_alpha)
        d_o = G * d_alpha
        d_q = -0.5 * alpha * d_alpha
        d_mx = -d_q * 2 * (a * dx + b * dy)
        d_my = -d_q * 2 * (b * dx + c * dy)
        rows = torch.cat([torch.stack([d_mx, d_my, d_q * dx * dx, d_q * 2 * dx * dy,
                                       d_q * dy * dy, d_o]), w * g_c, (w * g_z)[None]], 0)
        grad = torch.zeros(rows.shape[0], ctx.M, dtype=rows.dtype).index_add_(1, gid, rows).T
        return (grad[:, 0:2], grad[:, 2:5], grad[:, 5], grad[:, 6:6 + D], grad[:, 6 + D],
                None, None, None, None)


def composite(pr: Projected, colors: torch.Tensor, width: int, height: int,
              background: torch.Tensor | None = None, kernel: str | None = None
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Render ``pr`` with per-Gaussian ``colors`` [M, D] → (image [H, W, D], alpha [H, W, 1],
    accumulated depth Σ w·z [H, W, 1], number of pairs). ``kernel``: see
    :func:`resolve_kernel` (None: ``DEFAULT_KERNEL``)."""
    order = torch.argsort(pr.depths.detach(), stable=True)
    pr_s = Projected(pr.ids[order], pr.means2d[order], pr.conics[order], pr.depths[order],
                     pr.opacities[order], pr.extents[order], pr.radii[order])
    colors = colors[order]
    D = colors.shape[1]
    if resolve_kernel(kernel or DEFAULT_KERNEL) == "numba":
        from reconstruction.splats.raster_numba import CompositeNumba

        info: dict = {}
        out = CompositeNumba.apply(pr_s.means2d, pr_s.conics, pr_s.opacities, colors,
                                   pr_s.depths, pr_s.extents, width, height, info)
        n_pairs = info["n_pairs"]
    else:
        gid, pix = pixel_pairs(pr_s, width, height)
        n_pairs = len(gid)
        if n_pairs:
            out = _Composite.apply(pr_s.means2d, pr_s.conics, pr_s.opacities, colors,
                                   pr_s.depths, gid, pix, width, height * width)
        else:  # nothing on screen: still connected to the inputs so backward runs
            out = torch.zeros(height * width, D + 2, dtype=pr.means2d.dtype) \
                + 0.0 * (pr.means2d.sum() + colors.sum())
    out = out.reshape(height, width, D + 2)
    img, acc, dep = out[..., :D], out[..., D:D + 1], out[..., D + 1:]
    if background is not None:
        img = img + (1.0 - acc) * background.to(img.dtype)
    return img, acc, dep, n_pairs
