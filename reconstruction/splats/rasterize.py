"""The one rasterization entry point, after ``gsplat.rasterization``, with two backends.

``cpu`` is ours (``project`` + ``raster_cpu``, compositing in compiled loops of
``raster_numba`` when numba is installed, else in torch; float32 or float64);
``gsplat`` is the CUDA library (optional extra ``gpu``), imported only when asked for.
``auto`` picks gsplat when CUDA and gsplat are both present, else cpu.

Conventions: ``viewmats`` world-to-camera (OpenCV axes), ``Ks`` with pixel centres at integer
coordinates (OpenCV; gsplat's centres sit at +0.5, so its backend shifts cx, cy), opacities
in [0, 1], linear scales, quaternions (w, x, y, z).
"""

from __future__ import annotations

import importlib.util

import torch

from reconstruction.splats.project import project
from reconstruction.splats.raster_cpu import composite
from reconstruction.splats.sh import eval_sh

BACKENDS = ("auto", "cpu", "gsplat")
RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
RASTERIZE_MODES = ("classic", "antialiased")


class BackendUnavailable(ValueError):
    """The requested backend cannot run here; the message says what is missing."""


def gsplat_available() -> bool:
    return torch.cuda.is_available() and importlib.util.find_spec("gsplat") is not None


def resolve_backend(name: str) -> str:
    """'auto' → the best backend present; 'gsplat' without CUDA or gsplat → a clear error."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")
    if name == "auto":
        return "gsplat" if gsplat_available() else "cpu"
    if name == "gsplat" and not gsplat_available():
        why = "no CUDA device" if not torch.cuda.is_available() else "gsplat is not installed"
        raise BackendUnavailable(
            f"backend 'gsplat' needs CUDA and the gsplat package ({why}); install the "
            "'gpu' extra (pip install -e '.[gpu]') on a CUDA machine, or use --backend cpu")
    return name


def rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width: int,
                  height: int, *, sh_degree: int | None = None, backgrounds=None,
                  render_mode: str = "RGB", near_plane: float = 0.01, far_plane: float = 1e10,
                  eps2d: float = 0.3, rasterize_mode: str = "classic", backend: str = "auto"):
    """Render C cameras → ``(render_colors [C,H,W,D'], render_alphas [C,H,W,1], meta)``.

    ``colors`` are per-Gaussian values [N, D] or, with ``sh_degree``, SH coefficients
    [N, K, 3]. ``render_mode`` appends accumulated ("D") or expected ("ED") depth, or renders
    depth alone. ``rasterize_mode`` "antialiased" compensates the eps2d blur's opacity gain
    (see :mod:`project`). ``meta["cameras"]`` holds, per camera, the visible Gaussians'
    ``gaussian_ids``, their ``means2d`` (kept for densification: ``.grad`` is filled by
    backward) and ``radii``.
    """
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    if rasterize_mode not in RASTERIZE_MODES:
        raise ValueError(f"rasterize_mode must be one of {RASTERIZE_MODES}, "
                         f"got {rasterize_mode!r}")
    if viewmats.ndim != 3 or Ks.ndim != 3 or len(viewmats) != len(Ks):
        raise ValueError(f"viewmats [C,4,4] and Ks [C,3,3] expected, got "
                         f"{tuple(viewmats.shape)} and {tuple(Ks.shape)}")
    n = len(means)
    for name, t, shape in (("quats", quats, (n, 4)), ("scales", scales, (n, 3)),
                           ("opacities", opacities, (n,))):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
    which = resolve_backend(backend)
    if which == "gsplat":
        from reconstruction.splats.gsplat_backend import rasterize_gsplat

        return rasterize_gsplat(means, quats, scales, opacities, colors, viewmats, Ks, width,
                                height, sh_degree=sh_degree, backgrounds=backgrounds,
                                render_mode=render_mode, near_plane=near_plane,
                                far_plane=far_plane, eps2d=eps2d,
                                rasterize_mode=rasterize_mode)
    imgs, alphas, cams = [], [], []
    for c in range(len(viewmats)):
        pr = project(means, quats, scales, opacities, viewmats[c], Ks[c], width, height,
                     near=near_plane, far=far_plane, eps2d=eps2d,
                     antialiased=rasterize_mode == "antialiased")
        if sh_degree is not None:
            cam_centre = -viewmats[c, :3, :3].T @ viewmats[c, :3, 3]
            dirs = means[pr.ids] - cam_centre
            dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            col = eval_sh(sh_degree, colors[pr.ids], dirs)
        else:
            col = colors[pr.ids]
        if pr.means2d.requires_grad:
            pr.means2d.retain_grad()
        bg = None if backgrounds is None else backgrounds[c]
        rgb_only = render_mode in ("D", "ED")
        img, acc, dep, n_pairs = composite(pr, col, width, height,
                                           None if rgb_only else bg)
        if render_mode.endswith("ED"):
            dep = dep / acc.clamp_min(1e-10)
        if render_mode in ("D", "ED"):
            img = dep
        elif render_mode != "RGB":
            img = torch.cat([img, dep], -1)
        imgs.append(img)
        alphas.append(acc)
        cams.append({"gaussian_ids": pr.ids, "means2d": pr.means2d, "radii": pr.radii,
                     "n_pairs": n_pairs})
    meta = {"cameras": cams, "width": width, "height": height, "backend": "cpu"}
    return torch.stack(imgs), torch.stack(alphas), meta
