"""Achieved view coverage measured from the inspection image (issue 7 part 5, closed loop).

No truth: the twin's prediction is the prior.  It says where to look (the leaf's predicted
pixels after the motion and at rest, widened by a margin for model and registration error),
what the leaf's two sides look like (colours learned from this image pair: the hidden side
where the prediction shows it, the other side where the before image shows the leaf at rest)
and what surface area a pixel stands for.  With a before image, only pixels that changed can
be the newly revealed side: the scene around the leaf stands still, so a neighbour's underside
that was already in view is not counted.  The tool the arm holds is in the after image too:
the twin's tool (fitted to what changed) is no change of the leaf, and its colours are not the
hidden side's.  The leaf's turn is fitted to the change, and the moved leaf's place with it (the
twin's hinge is not the true one, so the leaf lands centimetres from the twin's): first as
an image shift of the moved leaf, then as the hinge moved in 3D and the leaf re-rendered about
it, so the twin's occluders hide it where it lands.

Pixels are classified by nearest neighbours in Lab colour among three classes — hidden side,
the leaf's other side, everything else — then cleaned (opening, components that touch the
prior), and summed with the prediction's per-pixel area (nearest predicted pixel for pixels
the prediction did not cover).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy.spatial import cKDTree

if TYPE_CHECKING:
    from plans.coverage import CoveragePrediction

MARGIN_PX = 24  # search margin around the predicted leaf: ≈ 1.4 cm at 0.5 m with f = 880 px
CHANGE_LEVEL = 8.0  # Lab units (lightness weighted down): a pixel changed
LIGHTNESS_WEIGHT = 1.0  # lightness counts fully: a leaf over a like-coloured one differs in shading
MIN_SAMPLES = 40  # colour samples a class needs to be modelled
MAX_SAMPLES = 3000  # per class, for speed
K_NEAREST = 7
OTHER_LEVEL = 8.0  # Lab units: a leaf pixel this far from both its sides' colours ...
OTHER_RATIO = 0.5  # ... and twice as close to the surroundings' is not the leaf
SLACK_PX = 3  # the fitted leaf's outline is good to a few pixels
RING_PX = 8  # and to this many where the image changed (the twin's outline is not exact)
VEIN_PX = 3  # thin lines of the other colour inside the hidden side are veins
NOVEL_LEVEL = 12.0  # Lab units from every sample of the leaf's known side: the other side
COLOUR_WEIGHT = 0.25  # of the new colours' count agreement, and of their overlap, in the
# turn fit's score (beside the change's overlap, weight 1)
COLOUR_MIN_SHARE = 0.5  # of the planned visible hidden side: fewer new colours are not read
BESIDE_PX = 16  # what lay this near the leaf at rest is what its motion uncovers
DEEP_PX = 8  # this deep inside the predicted hidden side a pixel counts even if it is still
FIT_SPAN_DEG = 20.0  # the turn is searched this far either side of the planned one
SHIFT_PX = 12  # and the image shift (registration error) this far, then a quarter of it
HINGE_ERROR = 0.05  # m: the twin's hinge (its petiole's start) may be this far from the true
# one (measured 10–60 mm above the true attachment); the moved leaf is searched that far
TOOL_SHIFT_PX = 6  # the twin's tool lands 2–6 px (1–3 mm) from where the image shows it:
# searched this far; it does not move with the leaf's registration (the arm placed it)
STILL_SHARE = 0.5  # below this share of its place at rest changed, and this fit overlap, the
# leaf did not move (see _left_rest)
STILL_ERODE_PX = 4  # the inside of its place: the outline's pixels change with any shift
TOOL_PX = 2  # and then widened by this much: its outline's anti-aliasing and the change blur
REFIT_HINGE_STEPS_MM = (2, 1, 1)  # the hinge's place, refitted in 3D, by these steps
# (turn and hinge lie on a ridge: 2 mm across the axis is 3° of turn, bench painted scenes)
REFIT_PROBE_MM = 10  # the hinge moved this far to see how the leaf moves in the image with it
REFIT_SPAN_DEG = 24.0  # and the turn refitted this far either side about the new hinge
REFIT_HINGE_MAX = 0.03  # m: the refit's hinge offset bound (bench: the twin's hinge 10–27 mm off)
REFIT_DEPTH_MM = 10  # the hinge's offset along the camera's depth costs the refit's score
REFIT_DEPTH_WEIGHT = 0.01  # this much per (offset / REFIT_DEPTH_MM)², a tie-breaker
REFIT_PLACE_MM = 8  # and its hinge this far either way, on the first turn scan
REFIT_SHIFT_PX = 2  # the registration shift searched this far either way with the refit
CACHE_SIZE = 24  # predictions (turn, hinge) the fit keeps while it searches (~40 MB each)


@dataclass
class MeasuredCoverage:
    """Coverage achieved, as the image shows it."""

    coverage: float
    mask: np.ndarray  # (H, W) bool, pixels of the target leaf's hidden side
    notes: list[str] = field(default_factory=list)
    area: float = 0.0  # m², visible hidden-side area
    pixels: int = 0
    fitted_angle: float | None = None  # rad, the leaf's turn as the image shows it
    fitted_shift_px: tuple[int, int] | None = None  # the whole scene's image shift the fit found
    # (registration error), the moved leaf's further shift (the hinge's error) not included

    def summary(self) -> dict:
        return {"coverage": round(self.coverage, 4), "area_m2": self.area,
                "pixels": self.pixels, "notes": list(self.notes)}


def _disk(r: int) -> np.ndarray:
    r = max(int(r), 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _dilate(m: np.ndarray, r: int) -> np.ndarray:
    return cv2.dilate(m.astype(np.uint8), _disk(r)).astype(bool)


def _erode(m: np.ndarray, r: int) -> np.ndarray:
    return cv2.erode(m.astype(np.uint8), _disk(r)).astype(bool)


def _lab(img: np.ndarray, blur: bool = False) -> np.ndarray:
    if blur:  # against sensor noise when differencing; not for classifying (edges would mix)
        img = cv2.GaussianBlur(img, (3, 3), 0)
    return cv2.cvtColor(img, cv2.COLOR_RGB2Lab).astype(np.float32)


def _pick(feat: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x = feat[mask]
    if len(x) > MAX_SAMPLES:
        x = x[rng.choice(len(x), MAX_SAMPLES, replace=False)]
    return x


def _check_image(img, shape, what: str) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"{what} must be an H×W×3 uint8 RGB image, got {a.dtype} {a.shape}")
    if a.shape[:2] != shape:
        raise ValueError(f"{what} is {a.shape[1]}×{a.shape[0]} but the prediction is for "
                         f"{shape[1]}×{shape[0]} pixels (another camera mode?)")
    return a


def _area_per_pixel(pred: CoveragePrediction) -> np.ndarray:
    """m² per pixel everywhere: the prediction's own where its leaf is, elsewhere the median
    of its hidden-side pixels (of all its leaf pixels if it shows too few).  A pixel's area is
    depth² × solid angle / cos(view, normal); off the twin's leaf there is no twin surface to
    take the cos from, and the nearest twin pixel is an outline pixel, at a grazing angle (up
    to 1/MIN_COS times the area): the leaf's typical slant is the better guess there (saved
    bench attempts, true hidden-side masks: nearest-pixel areas summed to 1.06–1.6× the true
    area, this to 1.07–1.28×)."""
    src = pred.leaf_pixel_area if pred.leaf_pixel_area is not None else pred.pixel_area
    have = src > 0
    vis = pred.visible_mask & have
    base = src[vis] if vis.sum() >= MIN_SAMPLES else src[have]
    if not len(base):
        return np.zeros_like(src)
    return np.where(have, src, float(np.median(base)))


def measure_coverage(image_rgb: np.ndarray, prediction: CoveragePrediction, *,
                     image_before: np.ndarray | None = None, margin_px: int = MARGIN_PX,
                     seed: int = 0) -> MeasuredCoverage:
    """The coverage achieved, from the inspection image after the motion (and the image before
    it, if given), with ``prediction`` (made with ``masks=True``) as the prior.

    With a before image and a prediction that can be redone at other angles, the leaf's turn
    is first fitted to what changed in the image (the mechanics rarely turns a leaf by exactly
    the planned angle), and that fitted prediction is the prior for the rest.
    """
    pred = prediction
    shape = pred.leaf_mask.shape
    after = _check_image(image_rgb, shape, "image_rgb")
    before = None if image_before is None else _check_image(image_before, shape, "image_before")
    notes: list[str] = []
    rest = pred.rest_leaf_mask if pred.rest_leaf_mask is not None else pred.leaf_mask
    rest_vis = pred.rest_visible_mask if pred.rest_visible_mask is not None else \
        np.zeros(shape, bool)
    if pred.leaf_pixel_area is None:
        raise ValueError("the prediction has no per-pixel areas: predict with masks=True")
    if not (pred.leaf_mask | rest).any():
        return MeasuredCoverage(0.0, np.zeros(shape, bool),
                                ["the twin puts the leaf outside the image: nothing to measure"])
    rng = np.random.default_rng(seed)
    shift = None  # the fit's image shift (registration error), once fitted
    f_after = _lab(after)
    # the tool, held where the twin says (not moved by the leaf's fitted shift: the arm placed
    # it): its arrival is no change of the leaf, and what it covers is not seen (nor counted)
    tool = pred.tool_mask if pred.tool_mask is not None else np.zeros(shape, bool)
    changed = np.ones(shape, bool)
    f_before = None
    if before is not None:
        f_before = _lab(before)
        changed = _changed(_lab(after, blur=True), _lab(before, blur=True))
        if tool.any():
            tool, tool_note = _fit_tool(tool, changed)
            notes.append(tool_note)
    near_tool = _dilate(tool, TOOL_PX) if tool.any() else tool
    changed &= ~near_tool
    if before is not None:
        roi0 = _dilate(pred.leaf_mask | rest, margin_px)
        if (changed & roi0).sum() < MIN_SAMPLES:
            return _at_rest(pred, rest_vis, notes + [
                "nothing changed near the leaf: it did not move (slipped or was never "
                "touched); the twin's coverage at rest"])
        if pred.repredict is not None and pred.motion is not None:
            novel = _novel_pixels(f_after, f_before, changed & _dilate(
                pred.leaf_mask | rest, 2 * margin_px), rest, rest_vis, rng)  # the fit's roi
            pred, fit_note, still, shift = _fit_turn(pred, changed, rest, margin_px,
                                                     near_tool, novel)
            notes.append(fit_note)
            if still is not None:
                return _at_rest(pred, rest_vis, notes + [still])
            rest = pred.rest_leaf_mask if pred.rest_leaf_mask is not None else pred.leaf_mask
            if pred.rest_visible_mask is not None:
                rest_vis = pred.rest_visible_mask
    prior = pred.leaf_mask | rest
    roi = _dilate(prior, margin_px)
    cand = roi & changed
    # colour samples of the three classes: hidden side, the leaf's other side, the rest (with
    # the tool's colours from where the leaf cannot be in front of it, beyond the search
    # margin: nearer, the leaf may cover pixels where the twin sees the tool)
    tool_only = _erode(tool, 1) & ~roi
    oth_side = pred.leaf_mask & ~pred.visible_mask
    if f_before is not None:
        vis_s = np.concatenate([_pick(f_before, _erode(rest & ~rest_vis, 2), rng),
                                _pick(f_after, _erode(oth_side, 2) & cand, rng)])
        oth_s = np.concatenate([_pick(f_after, roi & ~_dilate(pred.leaf_mask, 4), rng),
                                _pick(f_before, roi & ~_dilate(rest, 4), rng),
                                _pick(f_after, tool_only, rng)])
    else:
        vis_s = _pick(f_after, _erode(oth_side, 2), rng)
        oth_s = np.concatenate([_pick(f_after, roi & ~_dilate(prior, margin_px // 2), rng),
                                _pick(f_after, tool_only, rng)])
    # (away from the edges of what changed too: an edge is half something that stood still)
    hid = _pick(f_after, _erode(pred.visible_mask, 2) & _erode(cand, 2), rng)
    if len(hid) < MIN_SAMPLES and f_before is not None:
        # the twin shows (almost) none of the hidden side, yet the leaf moved: colours new on
        # the moved leaf, unlike its known side and the tool's, are the hidden one (bench,
        # croton leaf 102: the ring and handle hid all of it; the tool's edges, where the
        # twin's tool is a pixel off, measured 0.93)
        known = np.concatenate([vis_s, _pick(f_after, tool_only, rng)])
        novel = _novel(f_after, _erode(pred.leaf_mask, 1) & cand, known, rng)
        notes.append(f"{len(hid)} px show the hidden side where it was predicted; "
                     f"{len(novel)} new colours on the moved leaf taken for it")
        hid = np.concatenate([hid, novel])
    if len(hid) < MIN_SAMPLES:
        return MeasuredCoverage(0.0, np.zeros(shape, bool),
                                notes + ["the hidden side shows nowhere near the leaf"],
                                fitted_angle=None if pred.motion is None
                                else float(pred.motion.angle), fitted_shift_px=shift)
    # the hidden side can only be where the (fitted) leaf is, a few pixels either way; in a ring
    # around it only where the image changed (the leaf moved in) and no pushed neighbour went
    core = roi & _dilate(pred.leaf_mask, SLACK_PX)
    if before is not None:  # a still pixel is a neighbour that was there, unless deep inside;
        # beside the tool the change test is blind: the colours decide there
        core &= changed | _erode(pred.visible_mask, DEEP_PX) | near_tool
    ring = roi & _dilate(pred.leaf_mask, RING_PX) & (changed | near_tool) & ~core
    if pred.change_mask is not None:
        ring &= ~(pred.change_mask & ~_dilate(pred.leaf_mask | rest, SLACK_PX))
    mask = np.zeros(shape, bool)
    # on the leaf: which side (its two colours), unless clearly something else shows there
    ys, xs = np.nonzero(core)
    if len(ys) and len(vis_s):
        f = f_after[ys, xs]
        side = _vote(f, [hid, vis_s])
        d_leaf = np.minimum(_nearest(f, hid), _nearest(f, vis_s))
        other = (_nearest(f, oth_s) < OTHER_RATIO * d_leaf) & (d_leaf > OTHER_LEVEL)
        keep = (side == 0) & ~other
        mask[ys[keep], xs[keep]] = True
    elif len(ys):
        mask[ys, xs] = _vote(f_after[ys, xs], [hid, oth_s]) == 0
    ys, xs = np.nonzero(ring)
    if len(ys):
        keep = _vote(f_after[ys, xs], [hid, vis_s, oth_s]) == 0
        mask[ys[keep], xs[keep]] = True
    # veins across the hidden side take the other side's colour (pepper veins are underside
    # green): close over them, within where the side may be, then drop specks
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, _disk(VEIN_PX)).astype(bool)
    mask &= core | ring
    # where the twin puts the tool the tool is the prior: a pixel there is the hidden side only
    # if its colour is clearly the hidden side's, not the tool's (the leaf may be in front of
    # the tool where the twin's leaf is not)
    ys, xs = np.nonzero(mask & near_tool)
    if len(ys):
        tool_s = _pick(f_after, tool_only, rng)
        if len(tool_s) >= MIN_SAMPLES:
            f = f_after[ys, xs]
            drop = ~(_nearest(f, hid) < OTHER_RATIO * _nearest(f, tool_s))
        else:
            drop = np.ones(len(ys), bool)
        mask[ys[drop], xs[drop]] = False
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _disk(1)).astype(bool)
    area_px = _area_per_pixel(pred)
    area = float(area_px[mask].sum())
    cov = float(np.clip(area / pred.leaf_area, 0.0, 1.0)) if pred.leaf_area > 0 else 0.0
    if area / max(pred.leaf_area, 1e-12) > 1.05:
        notes.append("measured area exceeds the twin's leaf area: clipped to 1")
    return MeasuredCoverage(cov, mask, notes, area, int(mask.sum()),
                            None if pred.motion is None else float(pred.motion.angle), shift)


def _shift(a: np.ndarray | None, dx: int, dy: int) -> np.ndarray | None:
    """``a`` moved by (dx, dy) pixels, zeros (False) where nothing moved in."""
    if a is None or (dx == 0 and dy == 0):
        return a
    out = np.zeros_like(a)
    H, W = a.shape[:2]
    out[max(dy, 0):H + min(dy, 0), max(dx, 0):W + min(dx, 0)] = \
        a[max(-dy, 0):H + min(-dy, 0), max(-dx, 0):W + min(-dx, 0)]
    return out


def _shifted(p: CoveragePrediction, dx: int, dy: int) -> CoveragePrediction:
    """The prediction's images moved by (dx, dy): what registration error does to them."""
    if dx == 0 and dy == 0:
        return p
    return dataclasses.replace(
        p, visible_mask=_shift(p.visible_mask, dx, dy), leaf_mask=_shift(p.leaf_mask, dx, dy),
        pixel_area=_shift(p.pixel_area, dx, dy),
        leaf_pixel_area=_shift(p.leaf_pixel_area, dx, dy),
        change_mask=_shift(p.change_mask, dx, dy),
        rest_leaf_mask=_shift(p.rest_leaf_mask, dx, dy),
        rest_visible_mask=_shift(p.rest_visible_mask, dx, dy),  # the tool: the arm's
        untooled=None if p.untooled is None else dataclasses.replace(
            p.untooled, leaf_mask=_shift(p.untooled.leaf_mask, dx, dy),
            visible_mask=_shift(p.untooled.visible_mask, dx, dy),
            leaf_pixel_area=_shift(p.untooled.leaf_pixel_area, dx, dy),
            depth=_shift(p.untooled.depth, dx, dy)))


def _shifted_leaf(p: CoveragePrediction, dx: int, dy: int) -> CoveragePrediction:
    """The moved leaf's images (not the leaf at rest, not the rest of the change) moved by
    (dx, dy): what an error in the hinge's place does (the leaf turns about another point).
    The tool stays: the leaf is moved as the twin renders it without the tool, then the tool
    hides what lands behind it (bench, pepper-3 leaf 104, attempt 3: the twin's tool hid the
    twin's leaf where the twin put it, the leaf in the image lay 25 px away; measured 0.29,
    true 0.81).  The neighbours' occlusion moves with the leaf as before: rendering the leaf
    alone and letting them hide it where it lands measured pepper-1 leaf 119 (no tool) 0.90
    against 0.96 true, 0.94 before — an image shift is a rough stand-in for the 3D move."""
    if dx == 0 and dy == 0:
        return p
    u = p.untooled
    if u is None:
        return dataclasses.replace(
            p, visible_mask=_shift(p.visible_mask, dx, dy),
            leaf_mask=_shift(p.leaf_mask, dx, dy), pixel_area=_shift(p.pixel_area, dx, dy),
            leaf_pixel_area=_shift(p.leaf_pixel_area, dx, dy))
    leaf = _moved_leaf_part(p, dx, dy)
    vis = _shift(u.visible_mask, dx, dy) & leaf
    area = np.where(leaf, _shift(u.leaf_pixel_area, dx, dy), 0.0)
    return dataclasses.replace(p, visible_mask=vis, leaf_mask=leaf,
                               pixel_area=np.where(vis, area, 0.0), leaf_pixel_area=area)


def _moved_hidden_part(p: CoveragePrediction, dx: int = 0, dy: int = 0,
                       leaf: np.ndarray | None = None) -> np.ndarray:
    """The moved leaf's visible hidden side moved by (dx, dy), as :func:`_shifted_leaf`
    moves it (the tool stays and hides by depth); ``leaf``: :func:`_moved_leaf_part` at the
    same shift, if the caller has it."""
    if p.untooled is None:
        return _shift(p.visible_mask, dx, dy)
    if leaf is None:
        leaf = _moved_leaf_part(p, dx, dy)
    return _shift(p.untooled.visible_mask, dx, dy) & leaf


def _moved_leaf_part(p: CoveragePrediction, dx: int = 0, dy: int = 0) -> np.ndarray:
    """The moved leaf's pixels moved by (dx, dy) (a hinge error): the leaf rendered without
    the tool, less where the tool (which stays) is nearer the camera (see
    :func:`_shifted_leaf`)."""
    u = p.untooled
    if u is None:
        return _shift(p.change_mask & p.leaf_mask, dx, dy)
    return _shift(u.leaf_mask, dx, dy) & ~(u.tool_depth < _shift(u.depth, dx, dy))


def _hinge_plane(axis: np.ndarray) -> np.ndarray:
    """Two unit directions across the hinge axis, the first as near the vertical as it gets:
    moving the hinge by e across the axis moves the turned leaf by (I − R) e, along the axis it
    changes nothing."""
    a = np.asarray(axis, np.float64)
    up = np.array([0.0, 0.0, 1.0]) - a * a[2]
    if np.linalg.norm(up) < 0.3:
        up = np.array([1.0, 0.0, 0.0]) - a * a[0]
    b1 = up / np.linalg.norm(up)
    return np.stack([b1, np.cross(a, b1)])


def _fit_turn(pred: CoveragePrediction, changed: np.ndarray, rest: np.ndarray,
              margin_px: int, near_tool: np.ndarray, novel: np.ndarray | None = None
              ) -> tuple[CoveragePrediction, str, str | None, tuple[int, int]]:
    """The prediction re-made at the turn angle, moved by the image shift (registration
    error) and its moved leaf by a further shift (hinge error), whose change (leaf and pushed
    neighbours, moved and uncovered) best covers what changed in the image: scans of the
    angle about the planned one, of the shift, then of the hinge shift, then refined, then the
    shift again with the moved leaf held where it landed; where the leaf moved, the moved
    leaf's shift is then turned into a hinge moved in 3D and the turn refitted about it
    (:func:`_refit_about_hinge`).  Returns the fitted prediction, a note, the still-leaf note
    (None where the leaf moved) and the shift.

    The change alone cannot tell a leaf passing edge-on from one turned past it (bench,
    alocasia leaf 100: a 55° turn fitted as 24°, change overlap 0.75 there and 0.65 at 55°,
    where the twin shows 0 and 3983 px of the hidden side), so where the image shows colours
    new on the moved leaf (``novel``, see :func:`_novel_pixels`) the score adds, weighted by
    COLOUR_WEIGHT, how near the twin's count of visible hidden-side pixels at that turn comes
    to theirs, and their overlap.  The count tells the turn: the twin's leaf lands centimetres
    off (its hinge), so the overlap alone grows with any larger hidden side (the same image:
    0.24 at 55°, 0.40 at 80°) while the count matches at the true turn (3172 new, 3412 at
    55°); the overlap tells where the moved leaf landed (the hinge shift).  Only where the
    new colours are at least COLOUR_MIN_SHARE of the hidden side the plan shows: fewer says
    the hidden side's colour was known already (a neighbour's underside beside the leaf) or
    the leaf hardly turned, and the count would pull the turn toward an edge-on leaf (bench,
    pepper-3 leaf 102: 433 new pixels, the turn fitted 2° from the truth where the twin's
    leaf shows 22 px of its hidden side; measured 0.00 for 0.93 true)."""
    a0 = float(pred.motion.angle)
    roi = _dilate(pred.leaf_mask | rest, 2 * margin_px)
    obs = changed & roi
    plane = _hinge_plane(pred.motion.axis)
    hinge0 = np.asarray(pred.motion.hinge, np.float64)
    first = (round(a0, 5), (0, 0))
    cache: dict = {first: pred}  # (angle, hinge offset in mm across the axis) → prediction

    def at(a: float, e: tuple[int, int] = (0, 0)) -> CoveragePrediction:
        key = (round(a, 5), e)
        if key not in cache:  # the leaf at rest is the same whatever the turn
            if len(cache) > CACHE_SIZE:  # a 1280×720 prediction holds ~40 MB
                del cache[next(k for k in cache if k != first)]
            p = pred.repredict(a) if e == (0, 0) else pred.repredict(
                a, hinge=hinge0 + 1e-3 * (np.asarray(e, np.float64) @ plane))
            cache[key] = dataclasses.replace(p, rest_leaf_mask=pred.rest_leaf_mask,
                                             rest_visible_mask=pred.rest_visible_mask,
                                             rest_coverage=pred.rest_coverage)
        return cache[key]

    new = None if novel is None else novel & roi & ~near_tool
    n_new = 0 if novel is None else int(new.sum())
    n_plan = int((_moved_hidden_part(pred) & roi & ~near_tool).sum())
    colour = n_new >= max(MIN_SAMPLES, COLOUR_MIN_SHARE * n_plan)

    def parts(a: float, dx: int, dy: int, hx: int = 0, hy: int = 0,
              e: tuple[int, int] = (0, 0)) -> tuple[float, float]:
        """How well the change, and the new colours, are covered at this turn, shifts and
        hinge."""
        p = at(a, e)
        leaf = None
        if p.change_mask is None:
            m = _shift(p.leaf_mask | rest, dx, dy)
        else:  # the moved leaf's part of the change moves with the hinge error too
            leaf = _moved_leaf_part(p, dx + hx, dy + hy)
            m = _shift(p.change_mask & ~p.leaf_mask, dx, dy) | leaf
        m &= roi & ~near_tool  # the tool stays where the arm put it
        change = float((m & obs).sum() / max((m | obs).sum(), 1))
        if not colour:
            return change, 0.0
        h = _moved_hidden_part(p, dx + hx, dy + hy, leaf) & roi & ~near_tool
        n_h = int(h.sum())
        count = min(n_h, n_new) / max(n_h, n_new, 1)
        return change, count + float((h & new).sum() / max((h | new).sum(), 1))

    def score(a: float, dx: int, dy: int, hx: int = 0, hy: int = 0,
              e: tuple[int, int] = (0, 0)) -> float:
        change, col = parts(a, dx, dy, hx, hy, e)
        return change + COLOUR_WEIGHT * col

    span = max(np.radians(FIT_SPAN_DEG), 0.5 * abs(a0))
    best, dx, dy = a0, 0, 0
    s = {a: score(a, 0, 0) for a in best + np.linspace(-span, span, 9)}  # the turn alone
    best = max(s, key=s.get)
    for r in (SHIFT_PX, SHIFT_PX // 4):  # then the shift at that turn
        _, dx, dy = max((score(best, dx + u, dy + v), dx + u, dy + v)
                        for u in (-r, 0, r) for v in (-r, 0, r))
    for _ in range(2):  # then both together, each time ± one step of the scan before
        span /= 4
        r = SHIFT_PX // 4
        _, best, dx, dy = max((score(a, dx + u, dy + v), a, dx + u, dy + v)
                              for a in best + np.linspace(-span, span, 9)
                              for u in (-r, 0, r) for v in (-r, 0, r))
    # the hinge: a turn by a about a point e from the twin's moves the leaf by 2 e sin(a/2), so
    # the moved leaf's shift lies within that disc (e ≤ HINGE_ERROR), not its square: a corner
    # of the square fitted a leaf that had turned 7° as turned 41° and 74 px off (bench,
    # anthurium leaf 103: 0.41 measured, 0 true)
    def reach(a: float) -> float:
        return 2 * HINGE_ERROR * abs(np.sin(a / 2)) * pred.px_per_m

    def hinged(a: float, hx: int, hy: int, sx: int | None = None, sy: int | None = None
               ) -> float:
        sx, sy = (dx, dy) if sx is None else (sx, sy)
        return score(a, sx, sy, hx, hy) if np.hypot(hx, hy) <= reach(a) + 1 else -np.inf

    hx = hy = 0
    r_h = reach(best)
    if np.isfinite(r_h) and r_h >= 2:
        step = max(int(round(r_h / 4)), 1)
        k = int(round(r_h / step))
        _, hx, hy = max((hinged(best, u * step, v * step), u * step, v * step)
                        for u in range(-k, k + 1) for v in range(-k, k + 1))
        while step > 1:
            step = max(step // 2, 1)
            _, hx, hy = max((hinged(best, hx + u, hy + v), hx + u, hy + v)
                            for u in (-step, 0, step) for v in (-step, 0, step))
        _, best, hx, hy = max((hinged(a, hx + u, hy + v), a, hx + u, hy + v)
                              for a in best + np.linspace(-span, span, 5)
                              for u in (-1, 0, 1) for v in (-1, 0, 1))
        # the registration shift was fitted before the hinge's, with the leaf still where the
        # twin's hinge puts it, so it took a part of the hinge's error; searched again with the
        # moved leaf held where it landed, only the still scene (the leaf's place at rest,
        # the neighbours) decides it
        tx, ty = dx + hx, dy + hy
        r = SHIFT_PX // 4
        for _ in range(SHIFT_PX // r):
            was = dx, dy
            _, dx, dy = max((hinged(best, tx - dx - u, ty - dy - v, dx + u, dy + v), dx + u,
                             dy + v) for u in (-r, 0, r) for v in (-r, 0, r))
            if (dx, dy) == was:  # a step from here lands here again
                break
        hx, hy = tx - dx, ty - dy
    sc = score(best, dx, dy, hx, hy)
    overlap = parts(best, dx, dy, hx, hy)[0]
    moved = f"the moved leaf ({hx}, {hy}) px more"
    fitted = _shifted(at(best), dx, dy)
    left = _left_rest(changed, fitted.rest_leaf_mask if fitted.rest_leaf_mask is not None
                      else _shift(rest, dx, dy), near_tool)  # its place, by the fitted shift
    still = left < STILL_SHARE and overlap < STILL_SHARE
    e = (0, 0)
    if (hx, hy) != (0, 0) and not still:
        # the image shift stands in for a hinge elsewhere, but it moves the leaf with what hid
        # it where the twin put it and hides nothing where it lands: about the twin's hinge
        # (18–27 mm above the true one, bench pepper-3) the twin's leaf at the true turn showed
        # half the pixels the real one does (311 of 660, 683 of 1288), the fit turned it 5–7°
        # too far to cover them and took the area per pixel from that pose.  So the shift is
        # turned into the hinge's place and the turn refitted about it, rendered (the twin's
        # occluders hide the leaf where it lands), kept where it fits at least as well.  (After
        # the still-leaf test: the refit's registration shift is its own, and a still leaf's
        # place must not move with it.)
        e3, a3, sc3, d3 = _refit_about_hinge(at, score, best, a0, dx, dy, (hx, hy))
        if e3 is not None and sc3 >= sc:
            e, best, sc, hx, hy = e3, a3, sc3, 0, 0
            dx, dy = d3
            moved = f"the hinge moved ({e[0]}, {e[1]}) mm across its axis"
    note = (f"leaf turn fitted to the image: {np.degrees(best):.1f}° (planned "
            f"{np.degrees(a0):.1f}°), shift ({dx}, {dy}) px, {moved}, score {sc:.2f}"
            + (f" (with {n_new} px of new colours)" if colour else
               f" (by the change alone: {n_new} px of new colours, {n_plan} of the hidden side "
               f"planned)"))
    still_note = None if not still else (
        f"the leaf is still where it was: {100 * left:.0f}% of its place at rest changed and "
        f"no turn of it fits the change (overlap {overlap:.2f}); it slipped off the ring: the "
        f"twin's coverage at rest")
    return _shifted_leaf(_shifted(at(best, e), dx, dy), hx, hy), note, still_note, (dx, dy)


def _leaf_centre_px(p: CoveragePrediction) -> np.ndarray | None:
    """Where the moved leaf is in the image (as the twin renders it, the tool aside)."""
    m = p.untooled.leaf_mask if p.untooled is not None else p.leaf_mask
    ys, xs = np.nonzero(m)
    return None if len(xs) < MIN_SAMPLES else np.array([xs.mean(), ys.mean()])


def _refit_about_hinge(at, score, a: float, a_plan: float, dx: int, dy: int,
                       h_px: tuple[int, int]):
    """The turn and the hinge offset (mm, across the axis, within REFIT_HINGE_MAX) that fit
    the image best, starting from the offset that moves the leaf turned by ``a`` by ``h_px``
    in the image (from how far REFIT_PROBE_MM each way moves it): turns about ``a`` and the
    planned ``a_plan``, each scored with the hinge that puts the leaf where the image shows it,
    then the hinge, narrowing.  Returns (offset, turn, score, registration shift), or Nones
    where the twin's leaf does not move with its hinge in the image.

    Same-image comparison on the eight-preset bench (the committed measurement driving the
    loop, 45 readings): mean abs(measured − true) 0.0656 → 0.0608, 9 better, 4 worse; on the
    18 readings it refitted, the fitted turn's error 4.7° → 2.9° on average."""
    c0 = _leaf_centre_px(at(a))
    none = None, None, None, None
    if c0 is None:
        return none
    J = []
    for q in ((REFIT_PROBE_MM, 0), (0, REFIT_PROBE_MM)):
        c = _leaf_centre_px(at(a, q))
        if c is None:
            return none
        J.append((c - c0) / REFIT_PROBE_MM)
    J = np.array(J).T  # px per mm
    if not np.abs(J).max() > 0:
        return none
    # the offset along which the leaf moves least in the image is the camera's depth: turning
    # the leaf further about a hinge moved toward the camera draws it the same (painted 2 cm
    # hinge scene: 140° at the true hinge and 161° with it 11 mm nearer score 1.406 and 1.405;
    # coverage 0.65 and 0.54), so the image cannot place it: the start leaves it at the twin's
    # (the pseudo-inverse drops it where it moves the leaf under a tenth as much), and the
    # refit's score charges for it, a tie-breaker, so it moves only where the score clearly
    # wants it
    Jinv = np.linalg.pinv(J, rcond=0.1)
    directions = np.linalg.svd(J)[2]  # in offset space: the image's strongest, then weakest
    weak = directions[-1]
    e_max = 1e3 * REFIT_HINGE_MAX
    target = c0 + np.asarray(h_px, np.float64)  # where the image-shift fit put the leaf

    def prior(q: tuple[int, int]) -> float:
        return REFIT_DEPTH_WEIGHT * float(np.asarray(q, np.float64) @ weak / REFIT_DEPTH_MM) ** 2

    def clip(q: np.ndarray) -> tuple[int, int]:
        n = float(np.linalg.norm(q))
        q = q * (e_max / n) if n > e_max else q
        return int(round(q[0])), int(round(q[1]))

    d = (dx, dy)
    r = 2 * REFIT_SHIFT_PX  # the first turn scan's, then REFIT_SHIFT_PX

    def best_shift(b: float, q: tuple[int, int]) -> tuple[float, tuple[int, int]]:
        """The score at turn b and hinge q with the registration shift near the current one
        (its error is partly the hinge's, taken by the image-shift fit: cheap, no render)."""
        return max((score(b, d[0] + u, d[1] + v, e=q) - prior(q), (d[0] + u, d[1] + v))
                   for u in (-r, 0, r) for v in (-r, 0, r))

    def placed(b: float, q: tuple[int, int]) -> tuple[int, int]:
        """The hinge near q that puts the leaf turned by b where the image-shift fit saw it:
        turn and hinge are coupled (a turn moves the leaf in the image, the hinge moves it
        back), so each turn is scored with its own hinge."""
        c = _leaf_centre_px(at(b, q))
        return q if c is None else clip(np.asarray(q, np.float64) + Jinv @ (target - c))

    e = clip(Jinv @ np.asarray(h_px, np.float64))
    # the first turns about the planned one too: the image-shift fit's turn took the hinge's
    # error (painted 2 cm hinge scene: 177° for 140°)
    span = np.radians(REFIT_SPAN_DEG)
    turns = np.r_[a + np.linspace(-span, span, 9), a_plan + np.linspace(-span, span, 9)]
    strong = directions[0] * REFIT_PLACE_MM
    sc = -np.inf
    for k, st in enumerate(REFIT_HINGE_STEPS_MM):  # turn (each with its hinge), then the hinge
        # (the first time each turn's hinge also a step either way along the image's strong
        # direction: where the tool hides the leaf the image-shift fit's place is off, painted
        # tool scene: 13 px where the leaf moved 30)
        steps = (0,) if k else (-2, -1, 0, 1, 2)
        sc, d, a, e = max((*best_shift(b, q), b, q) for b in turns for p in [placed(b, e)]
                          for q in dict.fromkeys(clip(p + j * strong) for j in steps))
        r = REFIT_SHIFT_PX
        turns = a + np.linspace(-span / 2, span / 2, 5)
        span /= 2
        sc, d, e = max((*best_shift(a, q), q) for q in
                       [(e[0] + u, e[1] + v) for u in (-st, 0, st) for v in (-st, 0, st)]
                       if np.hypot(*q) <= e_max)
    return e, a, sc, d


def _at_rest(pred: CoveragePrediction, rest_vis: np.ndarray, notes: list[str]
             ) -> MeasuredCoverage:
    """The measurement of a leaf that did not move: what the twin shows of it at rest."""
    rc = pred.rest_coverage if np.isfinite(pred.rest_coverage) else 0.0
    return MeasuredCoverage(float(rc), rest_vis.copy(), notes)


def _left_rest(changed: np.ndarray, rest: np.ndarray, near_tool: np.ndarray) -> float:
    """Share of the leaf's place at rest (its inside, where the tool is not) that changed.

    Why: a leaf that turned by a useful angle leaves its place or shows it with its texture
    and shading moved, so almost all of it changes; a leaf that slipped off the ring and sprang
    back leaves it as it was, while the ring and its sweep change pixels around it that a turn
    of the twin's leaf half-explains.  Saved bench attempts (pp-philodendron + anthurium,
    21 images): every moved leaf 0.82–1.00, every one that had not moved 0.00–0.32."""
    inner = _erode(rest, STILL_ERODE_PX) & ~near_tool
    n = int(inner.sum())
    return float((changed & inner).sum() / n) if n else 1.0


def _fit_tool(tool: np.ndarray, changed: np.ndarray) -> tuple[np.ndarray, str]:
    """The twin's tool moved by the image shift (within TOOL_SHIFT_PX) that puts most of it
    on pixels that changed: the tool arrived between the two images, so all of it changed."""
    ys, xs = np.nonzero(tool)
    r = TOOL_SHIFT_PX
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, tool.shape[0])
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, tool.shape[1])
    t, c = tool[y0:y1, x0:x1], changed[y0:y1, x0:x1]
    _, dx, dy = max(((_shift(t, u, v) & c).sum() - 0.01 * (abs(u) + abs(v)), u, v)
                    for u in range(-r, r + 1) for v in range(-r, r + 1))
    on = (_shift(t, dx, dy) & c).sum() / max(t.sum(), 1)
    return _shift(tool, dx, dy), (f"tool fitted to the image: shift ({dx}, {dy}) px, "
                                  f"{100 * on:.0f}% of it on changed pixels")


def _changed(f_after: np.ndarray, f_before: np.ndarray) -> np.ndarray:
    """Pixels whose colour changed (not just their shading) between the two images."""
    d = f_after - f_before
    d[..., 0] *= LIGHTNESS_WEIGHT
    dist = cv2.medianBlur(np.sqrt((d * d).sum(axis=2)).astype(np.float32), 5)  # keeps edges
    return _dilate(_erode(dist > CHANGE_LEVEL, 1), 1)



def _vote(f: np.ndarray, classes: list[np.ndarray]) -> np.ndarray:
    """Index of the class most of each colour's nearest samples belong to."""
    X = np.concatenate([c for c in classes if len(c)])
    y = np.concatenate([np.full(len(c), i) for i, c in enumerate(classes) if len(c)])
    k = min(K_NEAREST, len(X))
    _, nn = cKDTree(X).query(f, k=k)
    nn = nn.reshape(len(f), k)
    votes = np.stack([(y[nn] == i).sum(1) for i in range(len(classes))], 1)
    return votes.argmax(1)


def _nearest(f: np.ndarray, samples: np.ndarray) -> np.ndarray:
    if not len(samples):
        return np.full(len(f), np.inf)
    return cKDTree(samples).query(f, k=1)[0]


def _novel_pixels(f_after: np.ndarray, f_before: np.ndarray | None, where: np.ndarray,
                  rest: np.ndarray, rest_vis: np.ndarray, rng: np.random.Generator
                  ) -> np.ndarray | None:
    """Pixels at ``where`` (changed, near the leaf) whose colour is new: farther than
    NOVEL_LEVEL from every colour of the leaf's known side at rest (the before image where the
    twin puts the leaf and not its hidden side) and of what was just beside it then (what
    the leaf uncovers as it moves is mostly that: the lightbox, stems, other leaves).  Not the
    tool's: the fit leaves the tool's pixels out.  A neighbour's underside beside the leaf
    makes the hidden side's colour known, and the fit goes on by the change alone (bench,
    alocasia leaf 100 seen from 130°; from 145° 3100 of the 10 800 changed pixels are new).
    On a leaf whose sides differ these are the hidden side coming into view; the fit of the
    turn reads them.  None without a before image or enough known colours."""
    if f_before is None:
        return None
    known = _pick(f_before, _erode(rest & ~rest_vis, 2), rng)
    if len(known) < MIN_SAMPLES:
        return None
    beside = _dilate(rest, BESIDE_PX) & ~_dilate(rest, 4)
    known = np.concatenate([known, _pick(f_before, beside, rng)])
    out = np.zeros(where.shape, bool)
    ys, xs = np.nonzero(where)
    if len(ys):  # (the third nearest: one stray sample does not make a colour known)
        far = _far(f_after[ys, xs], known, k=3)
        out[ys[far], xs[far]] = True
    return out


def _far(f: np.ndarray, known: np.ndarray, k: int = 1) -> np.ndarray:
    """Whether each colour lies farther than NOVEL_LEVEL from its k-th nearest known one."""
    d = cKDTree(known).query(f, k=k)[0]
    return (d if k == 1 else d[:, -1]) > NOVEL_LEVEL


def _novel(feat: np.ndarray, where: np.ndarray, known: np.ndarray,
           rng: np.random.Generator) -> np.ndarray:
    """Colours at ``where`` farther than NOVEL_LEVEL from every ``known`` sample."""
    x = _pick(feat, where, rng)
    if not len(x) or not len(known):
        return x
    return x[_far(x, known)]
