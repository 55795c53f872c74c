"""The two CPU compositing kernels (compiled loops and the torch pair list) against the
reference renderer, finite differences and each other, on one and two threads."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_splat_rasterizer import _camera, _scene  # the same tiny scenes and camera

from reconstruction.splats import raster_cpu
from reconstruction.splats.project import project
from reconstruction.splats.rasterize import rasterization
from reconstruction.splats.reference import render_reference

pytest.importorskip("numba")
KERNELS = ["torch", "numba"]


@pytest.fixture(params=KERNELS)
def kernel(request, monkeypatch):
    monkeypatch.setattr(raster_cpu, "DEFAULT_KERNEL", request.param)
    return request.param


@pytest.mark.parametrize("mode", ["classic", "antialiased"])
def test_kernel_matches_reference(kernel, mode):
    W, H = 24, 18
    means, quats, scales, opac, colors = _scene(14, seed=5)
    view, K = _camera(W, H)
    bg = torch.tensor([0.7, 0.1, 0.3], dtype=torch.float64)
    out, alpha, meta = rasterization(means, quats, scales, opac, colors, view[None], K[None],
                                     W, H, backgrounds=bg[None], render_mode="RGB+D",
                                     rasterize_mode=mode, backend="cpu")
    img, acc, dep = render_reference(means.numpy(), quats.numpy(), scales.numpy(),
                                     opac.numpy(), colors.numpy(), view.numpy(), K.numpy(),
                                     W, H, background=bg.numpy(),
                                     antialiased=mode == "antialiased")
    assert meta["cameras"][0]["n_pairs"] > W * H
    np.testing.assert_allclose(out[0, ..., :3].numpy(), img, atol=1e-10)
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), acc, atol=1e-10)
    np.testing.assert_allclose(out[0, ..., 3].numpy(), dep, atol=1e-10)


def test_kernel_gradients_match_finite_differences(kernel):
    W, H = 12, 9
    means, quats, scales, opac, colors = _scene(6, seed=2, scale=0.06)
    view, K = _camera(W, H)
    bg = torch.tensor([0.3, 0.6, 0.2], dtype=torch.float64)
    inputs = tuple(t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors))

    def f(m, q, s, o, c):
        out, alpha, _ = rasterization(m, q, s, o, c, view[None], K[None], W, H,
                                      backgrounds=bg[None], render_mode="RGB+D",
                                      rasterize_mode="antialiased", backend="cpu")
        return out, alpha

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("threads", [1, 2])
def test_numba_matches_torch_kernel(threads):
    W, H = 40, 30
    means, quats, scales, opac, colors = _scene(40, seed=3)
    view, K = _camera(W, H)
    wts = torch.rand(H, W, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    res = {}
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for k in KERNELS:
            ps = [t.clone().requires_grad_(True) for t in (means, scales, opac, colors)]
            pr = project(ps[0], quats, ps[1], ps[2], view, K, W, H, antialiased=True)
            img, acc, dep, n = raster_cpu.composite(pr, ps[3][pr.ids], W, H, kernel=k)
            ((img * wts).sum() + 0.7 * acc.sum() + 0.3 * dep.sum()).backward()
            res[k] = (img, acc, dep, n, [p.grad for p in ps])
    finally:
        torch.set_num_threads(before)
    a, b = res["torch"], res["numba"]
    assert a[3] == b[3] > W * H
    for x, y in zip(a[:3] + tuple(a[4]), b[:3] + tuple(b[4]), strict=True):
        torch.testing.assert_close(y, x, atol=1e-12, rtol=1e-10)


def test_kernel_choice():
    assert raster_cpu.resolve_kernel("torch") == "torch"
    assert raster_cpu.resolve_kernel("auto") == "numba"
    with pytest.raises(ValueError, match="unknown CPU kernel"):
        raster_cpu.resolve_kernel("cuda")
