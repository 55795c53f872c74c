"""The surface a splat model renders: on its surface, blind to what is hidden inside it."""

import numpy as np
import pytest
import torch

from reconstruction.splats.model import init_splats
from reconstruction.splats.ply import write_ply as write_splats
from reconstruction.twin import splatsurface
from reconstruction.twin.loading import load_input, up_rotation
from reconstruction.twin.splatsurface import (
    labels_for_gaussians,
    render_surface,
    surface_from_splats,
    virtual_cameras,
)

R_SHELL = 0.05


def _shell_model(path, hidden=200, seed=0):
    """Opaque small Gaussians on a 5 cm sphere around (0, 0, 0.1), and ``hidden`` opaque ones
    inside it (like the Gaussians a trainer leaves inside the pot)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(6000, 3))
    shell = R_SHELL * d / np.linalg.norm(d, axis=1, keepdims=True)
    inner = rng.uniform(-0.02, 0.02, size=(hidden, 3))
    pts = np.concatenate([shell, inner]) + [0.0, 0.0, 0.1]
    col = np.tile([0.2, 0.6, 0.2], (len(pts), 1))
    m = init_splats(torch.tensor(pts), torch.tensor(col), 0.002, 0, opacity=0.95)
    write_splats(path, m)
    return pts, len(shell)


@pytest.fixture(scope="module")
def shell(tmp_path_factory):
    """The shell model, and its surface rendered once with small images and few views."""
    f = tmp_path_factory.mktemp("shell") / "splats.ply"
    pts, n_shell = _shell_model(f)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(splatsurface, "PIXEL_M", 0.002)
        mp.setattr(splatsurface, "ELEVATIONS_DEG", (15.0, 50.0))
        mp.setattr(splatsurface, "AZIMUTHS", 6)
        s = surface_from_splats(f, np.eye(3))
        c = load_input(f)
    return f, pts, n_shell, s, c


def test_cameras_look_at_the_box_centre_for_any_up_axis():
    for up in ("z", "y", "-x"):
        R = up_rotation(up)  # rows: z-up axes in input coordinates
        lo, hi = np.array([-0.1, -0.1, 0.0]), np.array([0.1, 0.1, 0.3])
        views, K = virtual_cameras(lo, hi, R, elevations=(20.0,), azimuths=4, size=100)
        centre_in = R.T @ (0.5 * (lo + hi))
        up_in = R.T @ np.array([0.0, 0.0, 1.0])
        for vm in views:
            p = vm[:3, :3] @ centre_in + vm[:3, 3]
            assert p[2] > 0
            assert np.allclose(K[:2, :2] @ (p[:2] / p[2]) + K[:2, 2], [49.5, 49.5], atol=1e-6)
        for vm in views[:-1]:  # ring views: image y points down, against up
            assert (vm[:3, :3] @ up_in)[1] < -0.5


def test_median_depth_is_the_front_surface(tmp_path):
    f = tmp_path / "splats.ply"
    _shell_model(f)
    from reconstruction.splats.ply import read_ply

    model = read_ply(f)
    eye = np.array([0.0, -0.3, 0.1])
    vm = splatsurface._look_at(eye, np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 1.0]))
    K = np.array([[200.0, 0, 49.5], [0, 200.0, 49.5], [0, 0, 1]])
    rgb, acc, depth = render_surface(model, vm, K, 100, 100)
    assert acc[50, 50] > 0.9 and acc[0, 0] < 0.1
    assert abs(depth[50, 50] - (0.3 - R_SHELL)) < 0.003  # the near side of the shell
    assert np.isnan(depth[0, 0])
    assert np.allclose(rgb[50, 50], [0.2, 0.6, 0.2], atol=0.05)


def test_a_flat_gaussian_seen_at_a_slant_puts_its_surface_on_its_plane():
    """One 2 cm disc, 0.1 mm thin, tilted 60° from the view: every surface pixel lies on the
    disc's plane (its centre's depth puts them up to 4.9 mm off it)."""
    from reconstruction.splats.model import Splats

    tilt = np.deg2rad(60.0)  # the disc's normal, 60° from the camera's axis (world −y)
    normal = np.array([0.0, -np.cos(tilt), np.sin(tilt)])
    # the quaternion turning the disc's thin axis (z) onto the normal
    ang = np.arccos(normal[2])
    axis = np.cross([0.0, 0.0, 1.0], normal)
    axis /= np.linalg.norm(axis)
    q = np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * axis])
    centre = np.array([0.0, 0.0, 0.1])
    model = Splats(means=torch.tensor(centre[None], dtype=torch.float32),
                   quats=torch.tensor(q[None], dtype=torch.float32),
                   log_scales=torch.log(torch.tensor([[0.01, 0.01, 0.0001]])),
                   logit_opacities=torch.tensor([6.0]), sh0=torch.full((1, 1, 3), 0.5),
                   shN=torch.zeros((1, 0, 3)))
    eye = np.array([0.0, -0.3, 0.1])
    vm = splatsurface._look_at(eye, centre, np.array([0.0, 0.0, 1.0]))
    K = np.array([[400.0, 0, 49.5], [0, 400.0, 49.5], [0, 0, 1]])
    _, acc, depth = render_surface(model, vm, K, 100, 100)
    m = (acc > 0.5) & np.isfinite(depth)
    assert m.sum() > 200
    pts = splatsurface._backproject(np.where(m, depth, 0.0), K, vm).reshape(100, 100, 3)[m]
    off = (pts - centre) @ normal
    assert np.abs(off).max() < 2e-4
    assert np.ptp(depth[m]) > 0.01  # the disc spans depths: the test sees a slant


def test_surface_lies_on_the_shell_and_hidden_gaussians_get_no_label(shell):
    _, pts, n_shell, s, _ = shell
    r = np.linalg.norm(s.points - [0.0, 0.0, 0.1], axis=1)
    assert len(s.points) > 3000 and s.n_views == 13  # 2 rings × 6 + one from above
    assert np.median(np.abs(r - R_SHELL)) < 0.002
    assert (r < R_SHELL - 0.01).mean() < 0.01  # nothing of the hidden core shows
    lab, seg, n_on = labels_for_gaussians(pts, s.points, np.full(len(s.points), 7),
                                          np.full(len(s.points), 3))
    # the rendered surface is the Gaussians' front (their σ is 2 mm), so not every shell
    # centre is within 3 mm of a surface point; none of the hidden ones is
    assert (lab[:n_shell] == 7).mean() > 0.6 and (lab[n_shell:] == -1).all()
    assert n_on == int((lab == 7).sum()) and (seg[lab == 7] == 3).all()


def test_splat_input_is_loaded_as_its_surface_in_metres(shell):
    f, pts, _, s, c = shell
    assert c.kind == "splats" and c.gaussians.shape == (len(pts), 3)
    assert len(c.points) == len(c.keep) == len(s.points) and c.keep.all()
    assert np.allclose(c.points, s.points)  # metres, z up already
    raw = load_input(f, splat_surface=False)
    assert len(raw.points) == len(pts) and raw.gaussians is None


def test_labels_for_gaussians_handles_nan_and_empty_surface():
    cen = np.array([[0.0, 0, 0], [np.nan, 0, 0], [1.0, 0, 0]])
    lab, seg, n = labels_for_gaussians(cen, np.array([[0.0, 0, 0.001]]), np.array([4]),
                                       np.array([9]))
    assert lab.tolist() == [4, -1, -1] and seg.tolist() == [9, -1, -1] and n == 1
    lab, _, n = labels_for_gaussians(cen, np.zeros((0, 3)), np.zeros(0, int), np.zeros(0, int))
    assert (lab == -1).all() and n == 0


def test_model_with_no_opaque_gaussian_is_a_clear_error(tmp_path):
    f = tmp_path / "splats.ply"
    m = init_splats(torch.zeros(5, 3), torch.zeros(5, 3), 0.002, 0, opacity=0.01)
    write_splats(f, m)
    with pytest.raises(ValueError, match="opaque"):
        surface_from_splats(f, np.eye(3))


def _metrics(path, config):
    import json

    (path.parent / "metrics.json").write_text(json.dumps({"gaussians": 1, "config": config}))


def test_the_surface_is_rendered_with_the_blur_the_model_was_fitted_with(tmp_path, monkeypatch):
    from reconstruction.splats.render import DEFAULT_EPS2D, DEFAULT_RASTERIZE_MODE
    from reconstruction.twin.splatsurface import fit_settings

    f = tmp_path / "splats.ply"
    _shell_model(f, hidden=0)
    assert fit_settings(f) == (DEFAULT_EPS2D, DEFAULT_RASTERIZE_MODE == "antialiased")
    _metrics(f, {"eps2d": 0.3})  # before the trainer had a rasterize mode: classic
    assert fit_settings(f) == (0.3, False)
    _metrics(f, {"eps2d": 0.1, "rasterize_mode": "antialiased"})
    assert fit_settings(f) == (0.1, True)
    seen = []
    real = splatsurface.render_surface

    def spy(model, vm, K, w, h, eps2d=0.3, antialiased=False):
        seen.append((eps2d, antialiased))
        return real(model, vm, K, w, h, eps2d, antialiased)

    monkeypatch.setattr(splatsurface, "render_surface", spy)
    monkeypatch.setattr(splatsurface, "MAX_PX", 128)
    surface_from_splats(f, np.eye(3))
    assert seen and set(seen) == {(0.1, True)}
    (tmp_path / "metrics.json").write_text("{not json")
    with pytest.raises(ValueError, match="metrics.json"):
        fit_settings(f)
    _metrics(f, {"eps2d": 0.1, "rasterize_mode": "sharp"})
    with pytest.raises(ValueError, match="rasterize_mode"):
        fit_settings(f)


def test_antialiased_rendering_keeps_a_thin_splat_faint():
    # a sub-pixel splat: blurred to eps2d it keeps its peak opacity in classic mode (a fat,
    # opaque silhouette), and only its integrated alpha when opacity-compensated
    m = init_splats(torch.tensor([[0.0, 0.0, 0.1]]), torch.tensor([[0.2, 0.6, 0.2]]), 0.0002, 0,
                    opacity=0.95)
    vm = splatsurface._look_at(np.array([0.0, -0.3, 0.1]), np.array([0.0, 0.0, 0.1]),
                               np.array([0.0, 0.0, 1.0]))
    K = np.array([[200.0, 0, 24.5], [0, 200.0, 24.5], [0, 0, 1]])
    _, a_classic, _ = render_surface(m, vm, K, 50, 50, 0.3, False)
    _, a_aa, _ = render_surface(m, vm, K, 50, 50, 0.3, True)
    assert a_classic.max() > 0.3 and a_aa.max() < 0.2 * a_classic.max()
