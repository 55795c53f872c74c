"""Masking: IoU against the simulator's true masks on a few views of three plants; SAM 2 errors.

The full 96-view figures come from ``python -m sim.bench.masking`` (sim/bench/masking.py).
"""

import numpy as np
import pytest

from reconstruction.masking import (
    BackgroundModel,
    LightboxMasker,
    MaskContext,
    Masker,
    MaskingError,
    Sam2Masker,
    iou,
)
from sim import ids
from sim.plants.generator import POT_ID
from sim.scan_render import render_scan
from sim.station import build_sim_station
from station.station_file import load_station_file


@pytest.fixture(scope="module")
def cfg():
    return load_station_file().data


def _views(cfg, plant, stops=1):
    station = build_sim_station(cfg, plant_name=plant, with_arm=False)
    with station:
        scan = render_scan(station, stops=stops, detect=False, progress=False)
        truth = {eye: station.world.last_truth[eye].ids for eye in station.world.last_truth}
    return scan.views, truth


@pytest.mark.parametrize("plant", ["pepper-1", "anthurium", "croton"])
def test_lightbox_masker_matches_truth(cfg, plant):
    views, truth = _views(cfg, plant)
    m = LightboxMasker()
    assert isinstance(m, Masker)
    scores = []
    for v in views:
        pred = m.mask(v.image, MaskContext(eye=v.eye, stop=v.stop))
        assert pred.dtype == bool and pred.shape == v.image.shape[:2]
        scores.append(iou(pred, v.mask))
    assert np.mean(scores) >= 0.97, scores
    assert min(scores) >= 0.93, scores
    # the marker stuck on the pot is not plant (last stop's id images)
    for v in views:
        pot_marker = truth[v.eye] == ids.POT_MARKER
        if pot_marker.any():
            pred = m.mask(v.image)
            assert (pred & pot_marker).sum() <= 0.05 * pot_marker.sum()


@pytest.mark.parametrize("plant", ["alocasia", "chroma-belize"])
def test_a_black_pot_against_the_white_lightbox_is_kept(cfg, plant):
    # the dark pot's surroundings are mostly white (the lightbox), like a marker's black
    # cells; but it is larger than any whole marker in the image, which no marker's black
    # part is (before: 0.0 of the pot in these views; masking IoU 0.62 / 0.81 over 4 stops)
    views, truth = _views(cfg, plant)
    m = LightboxMasker()
    for v in views:
        if v.eye.startswith("zed-lower"):  # the pot face-on, in full view
            assert m.mask(v.image)[truth[v.eye] == POT_ID].mean() >= 0.95


def test_turntable_and_markers_are_removed(cfg):
    views, truth = _views(cfg, "pepper-1")
    m = LightboxMasker()
    for v in views:
        t = truth[v.eye]
        props = (t == ids.TURNTABLE) | (t >= ids.TURNTABLE_MARKER_BASE) & (
            t < ids.POT_MARKER) | (t == ids.LIGHTBOX)
        assert (m.mask(v.image) & props).sum() <= 0.002 * props.sum()


def test_background_model_lookup_order():
    bg = BackgroundModel()
    a, b, c = (np.full((4, 4, 3), k, np.uint8) for k in (1, 2, 3))
    bg.add(a)
    bg.add(b, eye="L")
    bg.add(c, eye="L", stop=3)
    assert bg.lookup("L", 3) is c and bg.lookup("L", 4) is b and bg.lookup("R", 3) is a
    assert len(bg) == 3


def test_background_difference_finds_an_achromatic_object():
    rng = np.random.default_rng(0)
    bg = np.clip(rng.normal(215, 2, (60, 80, 3)), 0, 255).astype(np.uint8)
    img = bg.copy()
    img[20:40, 30:50] = 30  # a black pot, invisible to colour thresholds
    model = BackgroundModel()
    model.add(bg, eye="L", stop=0)
    got = LightboxMasker(background=model).mask(img, MaskContext(eye="L", stop=0))
    want = np.zeros(bg.shape[:2], bool)
    want[20:40, 30:50] = True
    assert iou(got, want) > 0.95
    assert not LightboxMasker().params.grabcut  # default: see report


def test_rejects_bad_images():
    with pytest.raises(MaskingError, match="uint8 RGB"):
        LightboxMasker().mask(np.zeros((4, 4), np.uint8))


def test_sam2_needs_a_path():
    with pytest.raises(MaskingError, match="needs a checkpoint path.*never downloads"):
        Sam2Masker(None)


def test_sam2_missing_checkpoint_file(tmp_path):
    with pytest.raises(MaskingError, match="checkpoint not found at .*sam2.1_hiera_small.pt"):
        Sam2Masker(tmp_path / "sam2.1_hiera_small.pt")
    with pytest.raises(MaskingError, match="is not a file"):
        Sam2Masker(tmp_path)


def test_sam2_unknown_config(tmp_path):
    ck = tmp_path / "weights.pt"
    ck.write_bytes(b"x")
    with pytest.raises(MaskingError, match="model_config="):
        Sam2Masker(ck)


def test_sam2_missing_package(tmp_path, monkeypatch):
    import importlib.util

    ck = tmp_path / "sam2.1_hiera_small.pt"
    ck.write_bytes(b"x")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "sam2" else real(name, *a))
    with pytest.raises(MaskingError, match="'sam2' package is not installed"):
        Sam2Masker(ck)
