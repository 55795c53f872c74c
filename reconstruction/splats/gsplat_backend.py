"""The gsplat (CUDA) backend behind ``rasterize.rasterization``; imported only when chosen."""

from __future__ import annotations

import torch


def rasterize_gsplat(means, quats, scales, opacities, colors, viewmats, Ks, width, height, *,
                     sh_degree, backgrounds, render_mode, near_plane, far_plane, eps2d,
                     rasterize_mode="classic"):
    """Call ``gsplat.rasterization`` once per camera and reshape its meta like ours."""
    import gsplat

    imgs, alphas, cams = [], [], []
    for c in range(len(viewmats)):
        K = Ks[c].clone()
        K[0, 2] += 0.5  # gsplat's pixel centres sit at +0.5
        K[1, 2] += 0.5
        bg = None if backgrounds is None else backgrounds[c : c + 1]
        img, acc, meta = gsplat.rasterization(
            means, quats, scales, opacities, colors, viewmats[c : c + 1], K[None], width,
            height, near_plane=near_plane, far_plane=far_plane, eps2d=eps2d,
            sh_degree=sh_degree, backgrounds=bg, render_mode=render_mode,
            rasterize_mode=rasterize_mode, packed=False)
        m2 = meta["means2d"]
        if m2.requires_grad:
            m2.retain_grad()
        radii = meta["radii"][0]
        if radii.ndim == 2:  # newer gsplat: per-axis radii
            radii = radii.max(-1).values
        ids = torch.nonzero(radii > 0).squeeze(1)
        imgs.append(img[0])
        alphas.append(acc[0])
        cams.append({"gaussian_ids": ids, "means2d": m2, "radii": radii[ids],
                     "means2d_full": True, "n_pairs": None})
    meta = {"cameras": cams, "width": width, "height": height, "backend": "gsplat"}
    return torch.stack(imgs), torch.stack(alphas), meta
