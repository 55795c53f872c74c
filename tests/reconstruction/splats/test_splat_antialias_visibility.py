"""Antialiased rasterization against the reference renderer and finite differences; blending
weights (visibility) against the reference renderer's own sums; pruning of unseen Gaussians;
the marker print mask; the view pyramid."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from test_splat_rasterizer import _camera, _scene  # the same tiny scenes and camera

from drivers.interfaces import CameraIntrinsics
from reconstruction.dataset import CaptureFrame
from reconstruction.splats.data import _markers, frame_to_view, frame_to_views
from reconstruction.splats.model import init_splats
from reconstruction.splats.rasterize import rasterization
from reconstruction.splats.reference import render_reference
from reconstruction.splats.visibility import blend_weights, prune_unseen


def test_antialiased_forward_matches_reference_and_keeps_mass():
    W, H = 24, 18
    means, quats, scales, opac, colors = _scene(12, seed=11, scale=0.01)
    view, K = _camera(W, H)
    out, alpha, _ = rasterization(means, quats, scales, opac, colors, view[None], K[None], W, H,
                                  rasterize_mode="antialiased", backend="cpu")
    img, acc, _ = render_reference(means.numpy(), quats.numpy(), scales.numpy(), opac.numpy(),
                                   colors.numpy(), view.numpy(), K.numpy(), W, H,
                                   antialiased=True)
    np.testing.assert_allclose(out[0].numpy(), img, atol=1e-10)
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), acc, atol=1e-10)
    _, a_classic, _ = rasterization(means, quats, scales, opac, colors, view[None], K[None], W,
                                    H, backend="cpu")
    assert float(alpha.sum()) < float(a_classic.sum())  # the blur no longer adds opacity
    with pytest.raises(ValueError, match="rasterize_mode"):
        rasterization(means, quats, scales, opac, colors, view[None], K[None], W, H,
                      rasterize_mode="mip", backend="cpu")


def test_antialiased_tiny_splat_keeps_its_integrated_alpha():
    """A splat far below a pixel: classic mode blows it up to eps2d at full opacity, the
    antialiased one keeps ∫α ≈ opacity·2π·sqrt(det Σ2) (before the 0.99 clamp)."""
    W = H = 15
    view, K = _camera(W, H)
    p_cam = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    means = (p_cam - view[:3, 3]) @ view[:3, :3]  # world point in front of the camera
    s = torch.full((1, 3), 0.05 / K[0, 0].item(), dtype=torch.float64)  # σ ≈ 0.05 px
    args = (means, torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64), s,
            torch.tensor([0.9], dtype=torch.float64), torch.ones(1, 3, dtype=torch.float64),
            view[None], K[None], W, H)
    _, a_aa, _ = rasterization(*args, rasterize_mode="antialiased", backend="cpu")
    _, a_cl, _ = rasterization(*args, backend="cpu")
    assert float(a_cl.sum()) > 0.9 * 2 * math.pi * 0.3 * 0.9  # ≈ o·2π·eps2d: fattened
    assert float(a_aa.sum()) < 0.05  # ≈ o·2π·σ² ≈ 0.014: what the splat really covers


def test_antialiased_gradients_match_finite_differences():
    W, H = 10, 8
    means, quats, scales, opac, colors = _scene(4, seed=13, scale=0.03)
    view, K = _camera(W, H)
    inputs = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]

    def f(m, q, s, o, c):
        out, a, _ = rasterization(m, q, s, o, c, view[None], K[None], W, H,
                                  rasterize_mode="antialiased", backend="cpu")
        return out, a

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


def _reference_weights(means, quats, scales, opac, view, K, W, H):
    """Σ_pixels w_i per Gaussian, from the reference renderer one Gaussian colour at a time."""
    out = np.zeros(len(means))
    for i in range(len(means)):
        c = np.zeros((len(means), 1))
        c[i] = 1.0
        img, _, _ = render_reference(means, quats, scales, opac, c, view, K, W, H)
        out[i] = img.sum()
    return out


def test_blend_weights_match_reference_sums():
    W, H = 20, 16
    means, quats, scales, opac, _ = _scene(8, seed=14, scale=0.03)
    view, K = _camera(W, H)

    class V:
        viewmat, width, height = view, W, H

    V.K = K
    params = {"means": means, "quats": quats, "log_scales": torch.log(scales),
              "logit_opacities": torch.logit(opac)}
    w = blend_weights(params, [V, V])
    ref = _reference_weights(means.numpy(), quats.numpy(), scales.numpy(), opac.numpy(),
                             view.numpy(), K.numpy(), W, H)
    assert ref.max() > 1.0
    np.testing.assert_allclose(w.numpy(), 2 * ref, rtol=1e-9, atol=1e-12)


def test_prune_unseen_drops_a_hidden_gaussian():
    """A Gaussian right behind an opaque wall is never seen: pruned; the wall stays."""
    W, H = 24, 18
    view, K = _camera(W, H)
    R, t = view[:3, :3], view[:3, 3]
    # an opaque 'wall' of splats 1 m in front of the camera, one small splat 5 cm behind it
    uv = torch.stack(torch.meshgrid(torch.linspace(-0.5, 0.5, 9, dtype=torch.float64),
                                    torch.linspace(-0.4, 0.4, 7, dtype=torch.float64),
                                    indexing="ij"), -1).reshape(-1, 2)
    cam = torch.cat([uv, torch.ones(len(uv), 1, dtype=torch.float64)], 1)
    cam = torch.cat([cam, torch.tensor([[0.0, 0.0, 1.05]], dtype=torch.float64)])
    world = (cam - t) @ R
    s = init_splats(world, torch.full((len(world), 3), 0.5), 0.08, 0, opacity=0.999)
    s.log_scales[-1] = math.log(0.01)

    class V:
        viewmat, width, height = view.float(), W, H

    V.K = K.float()
    s32 = s.to("cpu")
    s32 = type(s)(**{k: v.float() for k, v in s32.tensors().items()})
    kept, counts = prune_unseen(s32, [V], min_weight=1.0)
    assert counts["unseen_pruned"] >= 1
    behind = world[-1].float()
    assert not bool((kept.means == behind).all(-1).any())
    assert counts["unseen_kept"] == len(kept) and len(kept) >= 40


def _frame_with_marker(size=240):
    """A synthetic 4×4 ArUco print (one module of white quiet zone) on grey, no plant."""
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    mod = 10
    tag = cv2.aruco.generateImageMarker(d, 3, 6 * mod, borderBits=1)
    tag = cv2.copyMakeBorder(tag, mod, mod, mod, mod, cv2.BORDER_CONSTANT, value=255)
    img = np.full((size, size), 110, np.uint8)
    o = (size - tag.shape[0]) // 2
    img[o:o + tag.shape[0], o:o + tag.shape[1]] = tag
    rgb = np.repeat(img[..., None], 3, 2)
    K = CameraIntrinsics(size, size, 200.0, 200.0, (size - 1) / 2, (size - 1) / 2)
    T = np.eye(4)
    T[2, 3] = -1.0
    mask = np.zeros((size, size), bool)
    mask[:20, :20] = True
    return CaptureFrame(rgb, K, T, mask=mask, name="m"), o, tag.shape[0]


def test_marker_mask_covers_the_whole_print():
    f, o, n = _frame_with_marker()
    m = _markers(f.image, margin_px=0)
    print_px = np.zeros_like(m)
    print_px[o:o + n, o:o + n] = True
    assert m[print_px].mean() > 0.97  # the white quiet zone too, not only the black square
    assert (m & ~print_px).sum() < 0.05 * print_px.sum()


def test_view_pyramid_matches_single_levels():
    f, _, _ = _frame_with_marker()
    v1, v2 = frame_to_views(f, (1, 2))
    s2 = frame_to_view(f, 2)
    assert (v1.width, v2.width) == (240, 120)
    assert torch.equal(v2.coverage, s2.coverage) and torch.equal(v2.unknown, s2.unknown)
    assert torch.equal(v2.K, s2.K)
    with pytest.raises(ValueError, match="positive integer"):
        frame_to_views(f, (1, 0))
