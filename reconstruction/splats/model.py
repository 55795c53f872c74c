"""The splat model: raw, unconstrained parameters as the optimiser and the PLY file see them.

``means`` [N,3] (plant frame, m), ``quats`` [N,4] (w,x,y,z, unnormalised), ``log_scales``
[N,3], ``logit_opacities`` [N], ``sh0`` [N,1,3] (DC), ``shN`` [N,K-1,3]; the activated values
(exp, sigmoid, normalise) are what the rasterizer takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from reconstruction.splats.sh import num_sh_bases, rgb_to_sh

PARAM_NAMES = ("means", "quats", "log_scales", "logit_opacities", "sh0", "shN")


@dataclass
class Splats:
    means: torch.Tensor
    quats: torch.Tensor
    log_scales: torch.Tensor
    logit_opacities: torch.Tensor
    sh0: torch.Tensor
    shN: torch.Tensor

    def __len__(self) -> int:
        return len(self.means)

    @property
    def sh_degree(self) -> int:
        """The largest degree the stored coefficients allow."""
        k = 1 + self.shN.shape[1]
        return round(k ** 0.5) - 1

    def tensors(self) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k) for k in PARAM_NAMES}

    @property
    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.logit_opacities)

    @property
    def scales(self) -> torch.Tensor:
        return torch.exp(self.log_scales)

    def coeffs(self) -> torch.Tensor:
        return torch.cat([self.sh0, self.shN], 1)

    def to(self, device) -> Splats:
        return Splats(**{k: v.to(device) for k, v in self.tensors().items()})

    def detached(self) -> Splats:
        return Splats(**{k: v.detach().clone() for k, v in self.tensors().items()})


def init_splats(points: torch.Tensor, colors: torch.Tensor, spacing: float, sh_degree: int,
                opacity: float = 0.1) -> Splats:
    """Isotropic splats at ``points`` with ``colors`` in [0,1], sized to the point ``spacing``."""
    n = len(points)
    k = num_sh_bases(sh_degree)
    p = torch.as_tensor(points, dtype=torch.float32)
    return Splats(
        means=p.clone(),
        quats=torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, 1),
        log_scales=torch.full((n, 3), float(torch.log(torch.tensor(spacing)))),
        logit_opacities=torch.full((n,), float(torch.logit(torch.tensor(opacity)))),
        sh0=rgb_to_sh(torch.as_tensor(colors, dtype=torch.float32)).reshape(n, 1, 3),
        shN=torch.zeros(n, k - 1, 3),
    )
