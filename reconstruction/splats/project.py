"""EWA projection of 3D Gaussians into one pinhole camera (the maths of 3DGS / gsplat).

Camera convention: OpenCV axes, ``viewmat`` is world-to-camera (``T_cam_world``), ``K`` the
3×3 intrinsics with pixel centres at integer coordinates (OpenCV). The 2D covariance is
``J W Σ Wᵀ Jᵀ + eps2d·I`` with the perspective Jacobian ``J`` evaluated at the clamped
camera-space mean (gsplat clamps x/z, y/z to 1.3× the field of view so that Gaussians far
off-screen do not blow up).

``antialiased`` (gsplat's ``rasterize_mode="antialiased"``, Mip-Splatting's 2D filter) scales
each opacity by ``sqrt(det(Σ2) / det(Σ2 + eps2d·I))`` so that the blur keeps a splat's
integrated alpha instead of growing it: in classic mode a sub-pixel splat blurred to eps2d
keeps its peak opacity, which fattens thin silhouettes (measured on pepper-1 at 320×180:
pixels with 0–10 % plant coverage rendered at alpha 0.29 on average).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

ALPHA_MIN = 1.0 / 255.0  # a pixel–Gaussian pair below this opacity is skipped (3DGS)
ALPHA_MAX = 0.99  # per-pair opacity clamp (3DGS)


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Unit rotation matrices [N, 3, 3] from quaternions [N, 4] (w, x, y, z; normalised here)."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)


def covariance_3d(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """Σ = R S Sᵀ Rᵀ [N, 3, 3] from unit-normalised quaternions and (linear) scales."""
    M = quat_to_rotmat(quats) * scales[:, None, :]
    return M @ M.transpose(1, 2)


@dataclass
class Projected:
    """Per-Gaussian screen-space quantities for the Gaussians that survive culling."""

    ids: torch.Tensor  # [M] indices into the input Gaussians
    means2d: torch.Tensor  # [M, 2] pixel coordinates
    conics: torch.Tensor  # [M, 3] (a, b, c) of the inverse 2D covariance
    depths: torch.Tensor  # [M] camera z
    opacities: torch.Tensor  # [M]
    extents: torch.Tensor  # [M, 2] half-width/height (px) where opacity·G ≥ 1/255 (no grad)
    radii: torch.Tensor  # [M] int, max of the extents (rounded up), like gsplat's radii


def project(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
            opacities: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor, width: int,
            height: int, *, near: float = 0.01, far: float = 1e10, eps2d: float = 0.3,
            antialiased: bool = False) -> Projected:
    """Project and cull (behind the near plane, too faint, or entirely off-screen)."""
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ R.T + t
    z = p[:, 2]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    keep = (z > near) & (z < far) & (opacities > ALPHA_MIN)
    ids = torch.nonzero(keep).squeeze(1)
    p, z, op = p[ids], z[ids], opacities[ids]
    cov_w = covariance_3d(quats[ids], scales[ids])
    cov_c = R @ cov_w @ R.T
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    tx = z * torch.clamp(p[:, 0] / z, -lim_xn, lim_xp)
    ty = z * torch.clamp(p[:, 1] / z, -lim_yn, lim_yp)
    zero = torch.zeros_like(z)
    J = torch.stack([fx / z, zero, -fx * tx / (z * z),
                     zero, fy / z, -fy * ty / (z * z)], -1).reshape(-1, 2, 3)
    cov2 = J @ cov_c @ J.transpose(1, 2)
    a = cov2[:, 0, 0] + eps2d
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + eps2d
    det = a * c - b * b
    if antialiased:
        det_raw = cov2[:, 0, 0] * cov2[:, 1, 1] - cov2[:, 0, 1] ** 2
        op = op * torch.sqrt((det_raw / det).clamp_min(0.0))
    means2d = torch.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)
    conics = torch.stack([c / det, -b / det, a / det], -1)
    with torch.no_grad():
        # Mahalanobis² at which opacity·exp(-q/2) falls to 1/255, and the ellipse's bounding box.
        q_max = 2.0 * torch.log(op / ALPHA_MIN).clamp_min(0)
        ext = torch.stack([torch.sqrt(q_max * a), torch.sqrt(q_max * c)], -1)
        on = ((det > 0) & (means2d[:, 0] + ext[:, 0] >= 0)
              & (means2d[:, 0] - ext[:, 0] <= width - 1)
              & (means2d[:, 1] + ext[:, 1] >= 0) & (means2d[:, 1] - ext[:, 1] <= height - 1))
        sel = torch.nonzero(on).squeeze(1)
    radii = torch.ceil(ext[sel].max(-1).values).to(torch.int32) if len(sel) else \
        torch.zeros(0, dtype=torch.int32)
    return Projected(ids[sel], means2d[sel], conics[sel], z[sel], op[sel], ext[sel], radii)

