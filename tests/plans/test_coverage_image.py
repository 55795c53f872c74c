"""Measured coverage on painted images of a synthetic twin: the prior, the fit, the fallbacks."""

import dataclasses

import numpy as np
import pytest
from test_coverage import INTR, cam_pose, facing_leaf, pot, stem, twin_of

from plans.coverage import TOOL_ID, LeafMotion, predict_coverage
from plans.coverage_image import measure_coverage

TOP = (60, 110, 40)  # leaf top: darker green
BACK = (118, 162, 88)  # underside: lighter
GREY = (205, 205, 200)


def paint(pred, rng, *, at_rest=False, extra=None):
    """An image of what ``pred`` predicts: grey background, the leaf's two sides in their
    colours, a little sensor noise; ``extra`` = (mask, colour) painted last."""
    img = np.empty(pred.leaf_mask.shape + (3,), np.float64)
    img[:] = GREY
    if at_rest:
        img[pred.rest_leaf_mask] = TOP
        img[pred.rest_visible_mask] = BACK
    else:
        img[pred.leaf_mask] = TOP
        img[pred.visible_mask] = BACK
    if extra is not None:
        img[extra[0]] = extra[1]
    img += rng.normal(0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture()
def scene():
    lf = facing_leaf()
    st = stem(3, [[0.012, -0.1, 0.05], [0.012, -0.1, 0.3]], 0.004, "main_stem")
    return twin_of(pot(), st, lf), lf


def test_painted_prediction_measures_as_predicted(scene):
    tw, lf = scene
    rng = np.random.default_rng(0)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    pred = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    assert 0.6 < pred.coverage < 0.95  # the stem hides a strip
    before, after = paint(pred, rng, at_rest=True), paint(pred, rng)
    with_before = measure_coverage(after, pred, image_before=before)
    assert with_before.coverage == pytest.approx(pred.coverage, abs=0.03)
    iou = (with_before.mask & pred.visible_mask).sum() / (with_before.mask |
                                                          pred.visible_mask).sum()
    assert iou > 0.9
    after_only = measure_coverage(after, pred)
    assert after_only.coverage == pytest.approx(pred.coverage, abs=0.03)


def test_what_the_image_hides_is_not_counted(scene):
    tw, lf = scene
    rng = np.random.default_rng(1)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    pred = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    half = pred.visible_mask.copy()
    rows = np.nonzero(half.any(axis=1))[0]
    half[: rows[len(rows) // 2]] = False  # the upper half of the revealed side ...
    hidden = pred.visible_mask & ~half
    # ... stays hidden behind something (grey) that stands in front, before and after
    in_front = (hidden, (150, 150, 160))
    after = paint(pred, rng, extra=in_front)
    got = measure_coverage(after, pred, image_before=paint(pred, rng, at_rest=True,
                                                           extra=in_front))
    want = pred.pixel_area[half].sum() / pred.leaf_area
    assert got.coverage == pytest.approx(want, abs=0.04)
    assert got.coverage < pred.coverage - 0.2


def test_the_turn_is_fitted_to_the_image(scene):
    tw, lf = scene
    rng = np.random.default_rng(2)
    planned = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(125))
    true = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(145))
    pred = predict_coverage(tw, 10, planned, cam_pose(), INTR, "underside")
    real = predict_coverage(tw, 10, true, cam_pose(), INTR, "underside")
    got = measure_coverage(paint(real, rng), pred, image_before=paint(real, rng, at_rest=True))
    assert np.degrees(got.fitted_angle) == pytest.approx(145, abs=4)
    assert got.coverage == pytest.approx(real.coverage, abs=0.04)
    assert any("fitted" in n for n in got.notes)


def test_a_leaf_that_did_not_move_keeps_its_rest_coverage(scene):
    tw, lf = scene
    rng = np.random.default_rng(3)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    pred = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    still = paint(pred, rng, at_rest=True)
    got = measure_coverage(still, pred, image_before=still)
    assert got.coverage == pred.rest_coverage == 0.0
    assert "did not move" in got.notes[0]


def test_a_leaf_still_at_rest_is_not_measured_from_changes_beside_it(scene):
    # the leaf slipped off the ring and sprang back; something of the hidden side's colour
    # (a neighbour's underside, swept along) came in where the twin's turned leaf would be
    tw, lf = scene
    rng = np.random.default_rng(5)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    pred = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    beside = pred.visible_mask & ~pred.rest_leaf_mask
    ys, xs = np.nonzero(beside)
    beside &= np.arange(beside.shape[1])[None, :] < np.median(xs)  # half of it
    assert beside.sum() > 500
    before = paint(pred, rng, at_rest=True)
    after = paint(pred, rng, at_rest=True, extra=(beside, BACK))
    got = measure_coverage(after, pred, image_before=before)
    assert got.coverage == pred.rest_coverage == 0.0
    assert "still where it was" in got.notes[-1]


DARK = (45, 45, 50)  # the ring tool


def _rod_in_front(scene):
    """The prediction of the leaf turned 140° with a 6 mm rod 0.2 m out in front of it."""
    tw, lf = scene
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    rod = [(np.array([-0.1, -0.05, 0.2]), np.array([0.1, -0.05, 0.2]), 0.006)]
    return predict_coverage(tw, 10, m, cam_pose(), INTR, "underside", tool_parts_W=rod)


def test_the_tool_arriving_is_no_change_of_the_leaf(scene):
    # the ring came in front of the leaf, which slipped and stayed at rest: nothing revealed
    rng = np.random.default_rng(4)
    pred = _rod_in_front(scene)
    assert (pred.tool_mask & pred.rest_leaf_mask).sum() > 500
    before = paint(pred, rng, at_rest=True)
    after = paint(pred, rng, at_rest=True, extra=(pred.tool_mask, DARK))
    got = measure_coverage(after, pred, image_before=before)
    assert got.coverage == pred.rest_coverage == 0.0
    assert "did not move" in got.notes[-1]


def test_what_the_tool_hides_is_not_counted_and_its_pixels_are_not_the_leaf(scene):
    # the leaf turned as planned, the ring's handle in front of its revealed side
    tw, lf = scene
    rng = np.random.default_rng(5)
    m = LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140))
    no_tool = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside")
    ys = np.nonzero(no_tool.visible_mask.any(1))[0]
    z = 0.2 - 0.2 * (ys.mean() - INTR.cy) / INTR.fy  # on that row's ray 0.2 m from the camera
    rod = [(np.array([-0.1, -0.3, z]), np.array([0.1, -0.3, z]), 0.003)]
    pred = predict_coverage(tw, 10, m, cam_pose(), INTR, "underside", tool_parts_W=rod)
    assert TOOL_ID in pred.occluders and pred.coverage < no_tool.coverage - 0.1
    before = paint(pred, rng, at_rest=True)
    # a tool about the colour of the hidden side (a grey ring in front of a greyish underside)
    after = paint(pred, rng, extra=(pred.tool_mask, (125, 150, 100)))
    got = measure_coverage(after, pred, image_before=before)
    assert got.coverage == pytest.approx(pred.coverage, abs=0.03)
    assert not (got.mask & pred.tool_mask).any()


def test_the_tool_is_found_where_the_image_shows_it(scene):
    # the twin's tool lands a few pixels off the real one (arm and calibration): no change
    rng = np.random.default_rng(6)
    pred = _rod_in_front(scene)
    real_tool = np.roll(pred.tool_mask, (-1, 4), axis=(0, 1))
    before = paint(pred, rng, at_rest=True)
    after = paint(pred, rng, at_rest=True, extra=(real_tool, DARK))
    got = measure_coverage(after, pred, image_before=before)
    assert got.coverage == 0.0 and "did not move" in got.notes[-1]
    assert "shift (4, -1)" in got.notes[0]


def test_the_moved_leaf_is_found_when_it_turned_about_another_hinge(scene):
    # the twin's hinge 2 cm above the true one: the real leaf lands ~35 px from the twin's
    tw, lf = scene
    rng = np.random.default_rng(7)
    x = np.array([1.0, 0, 0])
    pred = predict_coverage(tw, 10, LeafMotion(lf.base, x, np.radians(140)), cam_pose(), INTR,
                            "underside")
    real = predict_coverage(tw, 10, LeafMotion(lf.base - [0, 0, 0.02], x, np.radians(140)),
                            cam_pose(), INTR, "underside")
    assert (real.visible_mask & pred.visible_mask).sum() < 0.5 * real.visible_mask.sum()
    got = measure_coverage(paint(real, rng), pred, image_before=paint(real, rng, at_rest=True))
    assert got.coverage == pytest.approx(real.coverage, abs=0.05)
    iou = (got.mask & real.visible_mask).sum() / (got.mask | real.visible_mask).sum()
    assert iou > 0.8
    # the scene did not move (no registration error): the hinge's error is the moved leaf's
    # (the shift fitted before the hinge's, and kept, was (0, 18) px)
    assert np.hypot(*got.fitted_shift_px) <= 6


def test_the_hidden_sides_colours_fit_the_turn_the_change_alone_does_not(scene, monkeypatch):
    # about a hinge 2 cm off the twin's, the image-shift fit by the change alone fits 177° for
    # a 145° turn (the leaf edge-on past the camera covers what changed about as well); the
    # count of new colours matches the twin's hidden side near the true turn.  The refit about
    # a hinge moved in 3D lands near it either way, within the depth ridge: a hinge nearer the
    # camera and a larger turn draw the leaf alike (the 2 cm scene scores 1.400 at the truth,
    # 1.393 3° and 2 mm along it)
    import plans.coverage_image as ci

    tw, lf = scene
    x = np.array([1.0, 0, 0])
    pred = predict_coverage(tw, 10, LeafMotion(lf.base, x, np.radians(125)), cam_pose(), INTR,
                            "underside")
    real = predict_coverage(tw, 10, LeafMotion(lf.base - [0, 0, 0.02], x, np.radians(145)),
                            cam_pose(), INTR, "underside")
    rng = np.random.default_rng(2)
    after, before = paint(real, rng), paint(real, rng, at_rest=True)
    got = measure_coverage(after, pred, image_before=before)
    assert np.degrees(got.fitted_angle) == pytest.approx(145, abs=10)
    assert got.coverage == pytest.approx(real.coverage, abs=0.05)
    assert "the hinge moved" in " ".join(got.notes)
    weight = ci.COLOUR_WEIGHT
    monkeypatch.setattr(ci, "COLOUR_WEIGHT", 0.0)
    alone = measure_coverage(after, pred, image_before=before)
    assert np.degrees(alone.fitted_angle) == pytest.approx(145, abs=10)
    monkeypatch.setattr(ci, "_refit_about_hinge", lambda *a: (None,) * 4)  # the image shift's
    flat = measure_coverage(after, pred, image_before=before)
    assert np.degrees(flat.fitted_angle) > 165
    monkeypatch.setattr(ci, "COLOUR_WEIGHT", weight)
    colour = measure_coverage(after, pred, image_before=before)
    assert np.degrees(colour.fitted_angle) == pytest.approx(145, abs=8)


def test_pixels_off_the_twins_leaf_take_its_typical_area_not_its_outlines(scene):
    # the twin's outline is seen at a grazing angle (20× the area per pixel); the real leaf
    # lies 10 px off it: its pixels beyond the twin's leaf are not the twin's outline
    from plans.coverage_image import _area_per_pixel, _erode, _shift

    tw, lf = scene
    pred = predict_coverage(tw, 10, LeafMotion(lf.base, np.array([1.0, 0, 0]), np.radians(140)),
                            cam_pose(), INTR, "underside")
    L = pred.leaf_mask
    a = np.where(L, 1.0e-6, 0.0)
    outline = L & ~_erode(L, 1)
    a[outline] = 20e-6
    p = dataclasses.replace(pred, leaf_pixel_area=a, pixel_area=np.where(pred.visible_mask, a, 0))
    real = _shift(L, 10, 0)
    got = _area_per_pixel(p)[real]
    off = real & ~L
    assert off.sum() > 100
    assert np.all(got[off[real]] == pytest.approx(1.0e-6))
    assert got[(real & L & ~outline)[real]] == pytest.approx(1.0e-6)  # the twin's own there


def test_the_moved_leaf_is_found_where_the_tool_does_not_hide_it(scene):
    """The twin's hinge 2 cm above the true one, and the tool in front of where the twin puts
    the revealed side but not of where the real leaf lands: the measurement moves the leaf as
    the twin renders it alone and lets the tool hide only what lands behind it (before, what
    the tool hid of the twin's leaf stayed hidden however the leaf was moved: the bench's
    pepper-3 leaf 104 measured 0.29 where the truth was 0.81)."""
    tw, lf = scene
    rng = np.random.default_rng(8)
    x = np.array([1.0, 0, 0])
    z = 0.2 - 0.2 * (286 - INTR.cy) / INTR.fy  # the row of the twin's revealed side's top
    rod = [(np.array([-0.1, -0.3, z]), np.array([0.1, -0.3, z]), 0.006)]
    pred = predict_coverage(tw, 10, LeafMotion(lf.base, x, np.radians(140)), cam_pose(), INTR,
                            "underside", tool_parts_W=rod)
    real = predict_coverage(tw, 10, LeafMotion(lf.base - [0, 0, 0.02], x, np.radians(140)),
                            cam_pose(), INTR, "underside", tool_parts_W=rod)
    assert pred.coverage < 0.6 * real.coverage  # half the twin's revealed side behind it
    before = paint(real, rng, at_rest=True)
    after = paint(real, rng, extra=(real.tool_mask, DARK))
    got = measure_coverage(after, pred, image_before=before)
    assert got.coverage == pytest.approx(real.coverage, abs=0.05)
    iou = (got.mask & real.visible_mask).sum() / (got.mask | real.visible_mask).sum()
    assert iou > 0.8
