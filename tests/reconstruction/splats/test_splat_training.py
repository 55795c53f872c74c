"""Trainer, hull, evaluation and the reconstruct() entry point on a tiny synthetic capture
(ground-truth splats rendered by our rasterizer into a ring of cameras)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from drivers.interfaces import CameraIntrinsics
from reconstruction.dataset import CaptureDataset, CaptureFrame, write_dataset
from reconstruction.splats.data import load_views, split_views
from reconstruction.splats.hull import carve, visual_hull
from reconstruction.splats.model import init_splats
from reconstruction.splats.ply import read_ply
from reconstruction.splats.render import render_view
from reconstruction.splats.strategy import DefaultStrategy, StrategyConfig
from reconstruction.splats.train import TrainConfig, reconstruct, train

W, H, F = 48, 36, 60.0


def _ring(n=16, radius=0.5, height=0.15):
    """T_plant_cam (OpenCV) of cameras circling the z axis, looking at (0, 0, 0.06)."""
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        eye = np.array([radius * math.cos(a), radius * math.sin(a), height + 0.1 * (k % 2)])
        z = np.array([0, 0, 0.06]) - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], 1)
        T[:3, 3] = eye
        out.append(T)
    return out


def _truth():
    g = torch.Generator().manual_seed(0)
    n = 40
    means = torch.rand(n, 3, generator=g) * torch.tensor([0.08, 0.08, 0.12]) \
        - torch.tensor([0.04, 0.04, 0.0])
    s = init_splats(means, torch.rand(n, 3, generator=g), 0.012, 0, opacity=0.95)
    s.log_scales += 0.3 * torch.randn(n, 3, generator=g)
    return s


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    truth = _truth()
    K = CameraIntrinsics(W, H, F, F, (W - 1) / 2, (H - 1) / 2)
    Kt = torch.tensor(K.K, dtype=torch.float32)
    frames = []
    for i, T in enumerate(_ring()):
        V = torch.tensor(np.linalg.inv(T), dtype=torch.float32)
        with torch.no_grad():
            rgb, a, _ = render_view(truth, V, Kt, W, H, sh_degree=0,
                                    background=torch.tensor([0.9, 0.9, 0.9]),
                                    rasterize_mode="classic", eps2d=0.3)
        img = (rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
        frames.append(CaptureFrame(img, K, T, mask=a[..., 0].numpy() > 0.5, name=f"v{i:02d}"))
    root = tmp_path_factory.mktemp("cap")
    write_dataset(CaptureDataset(frames), root)
    return root


def _cfg(**kw):
    base = dict(iterations=120, downscale=1, sh_degree=1, sh_degree_every=60,
                init_gaussians=400, hull_voxel=0.006, backend="cpu", alpha_weight=1.0,
                eps2d=0.3,  # the blur the synthetic truth is rendered with
                strategy=StrategyConfig(refine_start=40, refine_stop=100, refine_every=20,
                                        reset_every=10_000, max_gaussians=1500))
    base.update(kw)
    return TrainConfig(**base)


def test_visual_hull_contains_the_truth(capture):
    views = load_views(capture)
    pts = visual_hull(views, voxel=0.005, coarse=0.02)
    assert 50 < len(pts)
    truth = _truth().means.numpy()
    assert carve(truth, views, dilate_px=1).mean() > 0.9
    assert not carve(np.array([[0.3, 0.3, 0.05]]), views)[0]  # far outside: carved
    # a point just beside the object is carved by a few views only: tolerance keeps it
    for r in np.linspace(0.0, 0.2, 81):  # walk outward until a few views carve the point
        near = np.array([[r, 0.0, 0.06]])
        misses = sum(not carve(near, [v])[0] for v in views)
        if misses:
            break
    assert 0 < misses < len(views)
    assert not carve(near, views, tolerance=misses - 1)[0]
    assert carve(near, views, tolerance=misses)[0]


def test_training_fits_and_densifies(capture):
    views = load_views(capture)
    tr, te = split_views(views, 8)
    assert len(te) == 2 and len(tr) == 14
    model, log = train(tr, _cfg(), progress=False)
    first, last = log["steps"][0], log["steps"][-1]
    assert last["loss"] < 0.6 * first["loss"]
    assert last["psnr"] > first["psnr"] + 3
    assert log["init_gaussians"] != len(model) or last["gaussians"] != 400
    again, _ = train(tr, _cfg(), progress=False)  # fixed seed: the same model
    assert torch.equal(again.means, model.means)


def test_reconstruct_writes_files_and_refuses_to_overwrite(capture, tmp_path):
    out = tmp_path / "splats"
    m = reconstruct(capture, out, _cfg(iterations=80), progress=False)
    assert (out / "splats.ply").is_file() and (out / "checkpoints" / "final.pt").is_file()
    doc = json.loads((out / "metrics.json").read_text())
    h = doc["heldout"]
    assert h["views"] == 2 and 0 <= h["alpha_iou"] <= 1 and h["psnr_in_mask"] > 15
    assert 0 <= h["floater_mass"] <= 1
    assert len(read_ply(out / "splats.ply")) == m["gaussians"]
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        reconstruct(capture, out, _cfg(iterations=5), progress=False)


def test_strategy_keeps_adam_state_in_step(capture):
    views = load_views(capture)
    s = init_splats(torch.zeros(10, 3), torch.rand(10, 3), 0.01, 0)
    params = {k: v.clone().requires_grad_(True) for k, v in s.tensors().items()}
    opts = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    strat = DefaultStrategy(StrategyConfig(refine_start=1, refine_every=1, grow_grad2d=0.0,
                                           prune_opa=0.0), scene_scale=1.0)
    rgb, a, meta = render_view(params, views[0].viewmat, views[0].K, W, H, sh_degree=0)
    (rgb.sum() + a.sum()).backward()
    strat.after_backward(params, meta)
    for o in opts.values():
        o.step()
    strat.step(1, params, opts)
    n = len(params["means"])
    assert n > 10
    for k, p in params.items():
        assert opts[k].param_groups[0]["params"][0] is p
        assert opts[k].state[p]["exp_avg"].shape == p.shape


def test_config_rejects_unknown_option():
    with pytest.raises(ValueError, match="unknown training option"):
        TrainConfig.from_dict({"iterashuns": 3})


def test_neighbour_spacing_of_a_grid():
    from reconstruction.splats.train import neighbour_spacing

    g = np.stack(np.meshgrid(*[np.arange(6.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.01
    assert abs(neighbour_spacing(g, chunk=50) - 0.01) < 1e-12


def test_aruco_markers_are_unknown_not_background():
    import cv2

    img = np.full((120, 160, 3), 230, np.uint8)
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(
        cv2.aruco.DICT_4X4_50), 3, 40)
    img[30:90, 80:140] = 255  # white quiet zone around the tag
    img[40:80, 90:130] = tag[..., None]
    mask = np.zeros((120, 160), bool)
    mask[40:80, 40:90] = True  # the "pot", with the tag stuck on its side
    from reconstruction.splats.data import frame_to_view

    v = frame_to_view(CaptureFrame(img, CameraIntrinsics(160, 120, 100, 100, 80, 60),
                                   np.eye(4), mask=mask, name="t"), downscale=2)
    u = v.unknown.numpy()
    assert u[20:40, 45:65].mean() > 0.9  # the tag (at half resolution)
    assert not u[:, :40].any() and not (u & (v.coverage.numpy() > 0.999)).any()
