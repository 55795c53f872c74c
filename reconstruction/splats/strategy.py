"""Densification, pruning and opacity reset, after gsplat's DefaultStrategy (3DGS's rules).

Every ``refine_every`` steps inside [refine_start, refine_stop): Gaussians whose mean
screen-space gradient exceeds ``grow_grad2d`` are cloned (small ones) or split in two (large
ones, scale / 1.6); faint ones (opacity < ``prune_opa``) and huge ones are pruned. Every
``reset_every`` steps opacities are clamped down so that unneeded Gaussians fade and get
pruned. ``max_gaussians`` caps growth (the CPU budget): past it, only the strongest grow.
Adam's moments follow every change (new entries start at zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from reconstruction.splats.project import quat_to_rotmat


@dataclass
class StrategyConfig:
    refine_start: int = 300
    refine_stop: int = 1000
    refine_every: int = 100
    reset_every: int = 3000
    grow_grad2d: float = 0.0002
    grow_scale3d: float = 0.01  # × scene scale: larger ones split, smaller ones clone
    prune_opa: float = 0.005
    prune_scale3d: float = 0.1  # × scene scale
    max_gaussians: int = 40_000


class DefaultStrategy:
    def __init__(self, cfg: StrategyConfig, scene_scale: float):
        self.cfg, self.scene_scale = cfg, scene_scale
        self.grad2d = self.count = None

    def _ensure(self, n):
        if self.grad2d is None or len(self.grad2d) != n:
            self.grad2d, self.count = torch.zeros(n), torch.zeros(n)

    def after_backward(self, params: dict, meta: dict) -> None:
        """Accumulate each visible Gaussian's screen-space mean gradient (in NDC units)."""
        self._ensure(len(params["means"]))
        W, H = meta["width"], meta["height"]
        for cam in meta["cameras"]:
            g = cam["means2d"].grad
            if g is None:
                continue
            ids = cam["gaussian_ids"]
            if cam.get("means2d_full"):
                g = g[0, ids]
            g = g.detach().cpu() * torch.tensor([W / 2.0, H / 2.0])
            self.grad2d.index_add_(0, ids.cpu(), g.norm(dim=-1))
            self.count.index_add_(0, ids.cpu(), torch.ones(len(ids)))

    def step(self, step: int, params: dict, optimizers: dict) -> dict:
        """Refine/prune/reset if due at ``step``; returns counts of what happened."""
        c, out = self.cfg, {}
        if c.refine_start <= step < c.refine_stop and step % c.refine_every == 0 and step > 0:
            out = self._refine(step, params, optimizers)
            self.grad2d = self.count = None
        if step > 0 and step % c.reset_every == 0 and step < c.refine_stop:
            with torch.no_grad():
                lim = math.log(2 * c.prune_opa / (1 - 2 * c.prune_opa))
                params["logit_opacities"].clamp_(max=lim)
            st = optimizers["logit_opacities"].state.get(params["logit_opacities"], {})
            for k in ("exp_avg", "exp_avg_sq"):
                if k in st:
                    st[k].zero_()
            out["reset"] = True
        return out

    def _refine(self, step, params, optimizers) -> dict:
        c = self.cfg
        n = len(params["means"])
        self._ensure(n)
        avg = self.grad2d / self.count.clamp_min(1)
        with torch.no_grad():
            scale_max = torch.exp(params["log_scales"]).max(-1).values.cpu()
            high = avg > c.grow_grad2d
            room = max(0, c.max_gaussians - n)
            if int(high.sum()) > room:  # over the cap: only the strongest may grow
                keep = torch.zeros_like(high)
                if room > 0:
                    keep[torch.topk(torch.where(high, avg, -1.0), room).indices] = True
                high = keep
            small = scale_max <= c.grow_scale3d * self.scene_scale
            clone, split = high & small, high & ~small
            n_clone, n_split = int(clone.sum()), int(split.sum())
            if n_clone or n_split:
                grown = {k: v[clone] for k, v in params.items()}
                if n_split:
                    halves = _split(params, split)
                    grown = {k: torch.cat([grown[k], halves[k]]) for k in grown}
                _extend(params, optimizers, grown)
                # split originals are replaced by their two halves
                _keep(params, optimizers,
                      ~torch.cat([split, torch.zeros(n_clone + 2 * n_split, dtype=torch.bool)]))
            opa = torch.sigmoid(params["logit_opacities"]).cpu()
            prune = opa < c.prune_opa
            if step > c.reset_every:
                prune |= torch.exp(params["log_scales"]).max(-1).values.cpu() > \
                    c.prune_scale3d * self.scene_scale
            n_prune = int(prune.sum())
            if n_prune:
                _keep(params, optimizers, ~prune)
        return {"cloned": n_clone, "split": n_split, "pruned": n_prune}


def _split(params, mask) -> dict:
    """Two samples from each selected Gaussian, scales / 1.6 (3DGS)."""
    scales = torch.exp(params["log_scales"][mask])
    R = quat_to_rotmat(params["quats"][mask])
    samples = torch.randn(2, len(scales), 3) * scales[None]
    means = params["means"][mask][None] + torch.einsum("nij,bnj->bni", R, samples)
    new = {k: v[mask].repeat(2, *[1] * (v.ndim - 1)) for k, v in params.items()}
    new["means"] = means.reshape(-1, 3)
    new["log_scales"] = torch.log(scales / 1.6).repeat(2, 1)
    return new


def _extend(params, optimizers, new: dict) -> None:
    m = len(new["means"])
    for k, p in params.items():
        _replace(params, optimizers, k, torch.cat([p.detach(), new[k].detach()]),
                 lambda s: torch.cat([s, torch.zeros(m, *s.shape[1:])]))


def _keep(params, optimizers, mask) -> None:
    for k, p in params.items():
        _replace(params, optimizers, k, p.detach()[mask], lambda s: s[mask])


def _replace(params, optimizers, key, value, fn) -> None:
    opt = optimizers[key]
    old = params[key]
    new = value.clone().requires_grad_(True)
    state = opt.state.pop(old, None)
    opt.param_groups[0]["params"] = [new]
    if state:
        for k in ("exp_avg", "exp_avg_sq"):
            state[k] = fn(state[k])
        opt.state[new] = state
    params[key] = new
