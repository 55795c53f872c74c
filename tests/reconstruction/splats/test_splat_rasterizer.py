"""The CPU rasterizer against a slow reference renderer and against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from reconstruction.splats.rasterize import (
    BackendUnavailable,
    gsplat_available,
    rasterization,
    resolve_backend,
)
from reconstruction.splats.reference import render_reference
from reconstruction.splats.sh import eval_sh, rgb_to_sh, sh_to_rgb


def _scene(n, seed, dtype=torch.float64, spread=0.25, scale=0.04):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * spread
    means[:, 2] += 1.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = scale * torch.exp(0.5 * torch.randn(n, 3, generator=g, dtype=dtype))
    opac = 0.2 + 0.7 * torch.rand(n, generator=g, dtype=dtype)
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


def _camera(width, height, dtype=torch.float64, f=None):
    f = f or 1.2 * width
    view = torch.eye(4, dtype=dtype)
    c, s = math.cos(0.28), math.sin(0.28)  # a turn about the camera's y axis
    view[:3, :3] = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=dtype)
    view[:3, 3] = torch.tensor([-0.25, -0.02, 0.05], dtype=dtype)
    K = torch.tensor([[f, 0, (width - 1) / 2 + 0.3], [0, f * 1.05, (height - 1) / 2 - 0.2],
                      [0, 0, 1]], dtype=dtype)
    return view, K


def test_forward_matches_reference_renderer():
    W, H = 24, 18
    means, quats, scales, opac, colors = _scene(12, seed=1)
    view, K = _camera(W, H)
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64)
    out, alpha, meta = rasterization(means, quats, scales, opac, colors, view[None], K[None],
                                     W, H, backgrounds=bg[None], render_mode="RGB+D",
                                     backend="cpu")
    img, acc, dep = render_reference(means.numpy(), quats.numpy(), scales.numpy(),
                                     opac.numpy(), colors.numpy(), view.numpy(), K.numpy(),
                                     W, H, background=bg.numpy())
    assert meta["cameras"][0]["n_pairs"] > W * H  # overlapping splats: a real compositing test
    assert acc.max() > 0.9 and acc.min() < 0.05
    np.testing.assert_allclose(out[0, ..., :3].numpy(), img, atol=1e-10)
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), acc, atol=1e-10)
    np.testing.assert_allclose(out[0, ..., 3].numpy(), dep, atol=1e-10)


def test_expected_depth_and_culling_behind_camera():
    W, H = 16, 12
    means, quats, scales, opac, colors = _scene(6, seed=2)
    view, K = _camera(W, H)
    behind = means.clone()
    behind[:, 2] = -behind[:, 2]  # all behind the camera
    _, a, _ = rasterization(behind, quats, scales, opac, colors, view[None], K[None], W, H,
                            backend="cpu")
    assert float(a.max()) == 0.0
    ed, a, _ = rasterization(means, quats, scales, opac, colors, view[None], K[None], W, H,
                             render_mode="ED", backend="cpu")
    _, acc, dep = render_reference(means.numpy(), quats.numpy(), scales.numpy(), opac.numpy(),
                                   colors.numpy(), view.numpy(), K.numpy(), W, H)
    on = acc > 0.1
    np.testing.assert_allclose(ed[0, ..., 0].numpy()[on], dep[on] / acc[on], rtol=1e-9)


def test_gradients_match_finite_differences():
    W, H = 10, 8
    means, quats, scales, opac, colors = _scene(4, seed=3, scale=0.06)
    view, K = _camera(W, H)
    bg = torch.tensor([[0.3, 0.6, 0.1]], dtype=torch.float64)
    inputs = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]

    def f(m, q, s, o, c):
        out, a, _ = rasterization(m, q, s, o, c, view[None], K[None], W, H, backgrounds=bg,
                                  render_mode="RGB+D", backend="cpu")
        return out, a

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def test_sh_gradients_and_dc_colour():
    rgb = torch.tensor([[0.1, 0.5, 0.9]], dtype=torch.float64)
    coeffs = torch.zeros(1, 16, 3, dtype=torch.float64)
    coeffs[:, 0] = rgb_to_sh(rgb)
    d = torch.tensor([[0.0, 0.6, 0.8]], dtype=torch.float64)
    for deg in range(4):
        np.testing.assert_allclose(eval_sh(deg, coeffs, d).numpy(), rgb.numpy(), atol=1e-12)
    np.testing.assert_allclose(sh_to_rgb(rgb_to_sh(rgb)).numpy(), rgb.numpy())
    W, H = 8, 6
    means, quats, scales, opac, _ = _scene(3, seed=4, scale=0.07)
    view, K = _camera(W, H)
    sh = (0.3 * torch.randn(3, 4, 3, generator=torch.Generator().manual_seed(5),
                            dtype=torch.float64)).requires_grad_(True)
    m = means.clone().requires_grad_(True)

    def f(m, sh):
        out, _, _ = rasterization(m, quats, scales, opac, sh, view[None], K[None], W, H,
                                  sh_degree=1, backend="cpu")
        return out

    assert torch.autograd.gradcheck(f, (m, sh), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_float32_close_to_float64():
    W, H = 40, 30
    scene = _scene(60, seed=6, scale=0.02)
    view, K = _camera(W, H)
    o64, a64, _ = rasterization(*scene, view[None], K[None], W, H, backend="cpu")
    o32, a32, _ = rasterization(*(t.float() for t in scene), view[None].float(),
                                K[None].float(), W, H, backend="cpu")
    assert float((o64 - o32.double()).abs().max()) < 1e-4
    assert float((a64 - a32.double()).abs().max()) < 1e-4


def test_backend_choice_and_errors():
    assert resolve_backend("cpu") == "cpu"
    assert resolve_backend("auto") == ("gsplat" if gsplat_available() else "cpu")
    with pytest.raises(ValueError, match="unknown backend"):
        resolve_backend("vulkan")
    if not gsplat_available():
        with pytest.raises(BackendUnavailable, match="--backend cpu"):
            resolve_backend("gsplat")
    scene = _scene(3, seed=7)
    view, K = _camera(8, 6)
    with pytest.raises(ValueError, match="scales"):
        rasterization(scene[0], scene[1], scene[2][:2], scene[3], scene[4], view[None],
                      K[None], 8, 6, backend="cpu")


@pytest.mark.skipif(not gsplat_available(), reason="needs CUDA and gsplat")
def test_gsplat_backend_matches_cpu():
    W, H = 64, 48
    scene = [t.float() for t in _scene(200, seed=8, scale=0.015)]
    view, K = _camera(W, H, dtype=torch.float32)
    o_cpu, a_cpu, _ = rasterization(*scene, view[None], K[None], W, H, backend="cpu")
    cuda = [t.cuda() for t in scene]
    o_gpu, a_gpu, _ = rasterization(*cuda, view[None].cuda(), K[None].cuda(), W, H,
                                    backend="gsplat")
    # gsplat stops a pixel once transmittance < 1e-4; that is all that may differ
    assert float((o_gpu.cpu() - o_cpu).abs().max()) < 2e-3
    assert float((a_gpu.cpu() - a_cpu).abs().max()) < 2e-3
    assert not math.isnan(float(o_gpu.sum()))
