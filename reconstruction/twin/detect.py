"""Which segments are leaves.

``paper_rule``: the paper's rule over all clusters — reject the three bottom-most, the two
tallest and those under 100 points; the rest are leaves.  ``is_leaf``: ours — a blade region
is a leaf if it is a sheet of plausible leaf size with enough points, joined to (or next to)
the plant's stem structure; a cloud with no stem structure has no leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruction.twin.frame import angular_coverage

PAPER_MIN_POINTS = 100
MIN_POINTS = 15
MIN_EXTENT, MAX_EXTENT = 0.005, 0.6  # m, leaf sizes we accept
MAX_GLOBAL_THICKNESS = 0.35  # sqrt(λ3/λ1) of the whole region: a sheet, however bent
NOISE_EXTENT = 10.0  # a leaf is at least this many times longer than the surface spread
# m: a blade this close to the stem structure counts as attached — a reconstruction can lose
# a thin petiole whole, leaving its blade up to the petiole's length from the stem: this
# covers the presets' short petioles (0.3-3.2 cm); a blade whose long petiole was lost lies
# farther out and is not told from a loose fragment (not handled)
NEAR_STEM = 0.035
# a small patch hugging the tube skeleton is the bulge where a petiole joins a stem (on
# reconstructed surfaces: 1–3 cm long, median 1–6 mm off the skeleton's surface); the
# presets' small leaves (1–2.5 cm) stand ≥ 5.5 mm off it in sampled clouds
JUNCTION_EXTENT = 0.03  # m
JUNCTION_OFFSET = 0.0045  # m
# a pot or its soil the frame did not find (a dark pot's smeared wall stops the ring fits, so
# the fitted pot ends low or is missing): a sheet round at least WALL_COVER of the plant's
# axis (10° sectors) at a nearly constant radius (IQR < WALL_IQR) of a pot's size is a wall
# (pp-philodendron's and chroma-belize's reconstructions: 0.36–0.58 round, IQR 6–10 mm); one
# that surrounds the axis (SURROUND) out to a pot's radius, level, is the soil (1.00, median
# radius 3.3–3.7 cm).  Leaves on the eight presets' sampled and reconstructed clouds: at most
# 0.75 round (a top leaf over the apex, IQR 34 mm); of those 2 cm or more out with an IQR
# under 15 mm, at most 0.19 round
WALL_COVER, WALL_IQR, WALL_MIN_R = 0.3, 0.01, 0.02
SURROUND, LEVEL = 0.9, 0.9


@dataclass
class Segment:
    """A cluster as the detectors see it."""

    key: int
    points: np.ndarray  # (n, 3) in W
    kind: str  # what the segmentation thinks: "pot", "soil", "stem", "blade"
    attached: bool = False  # touches or nearly touches a tube
    stem_distance: float = float("inf")
    stem_offset: float = float("inf")  # median distance from the tube skeleton's surface


def paper_rule(segments: list[Segment]) -> set[int]:
    """Keys of the segments the paper's rule calls leaves."""
    segs = [s for s in segments if len(s.points)]
    bottom = sorted(segs, key=lambda s: float(s.points[:, 2].min()))[:3]
    tall = sorted(segs, key=lambda s: -float(np.ptp(s.points[:, 2])))[:2]
    out = {s.key for s in bottom} | {s.key for s in tall}
    return {s.key for s in segs if s.key not in out and len(s.points) >= PAPER_MIN_POINTS}


def leaf_score(seg: Segment, have_stems: bool, spread: float = 0.0) -> float:
    """0 (not a leaf) … 1; 0 whenever a hard condition fails.  ``spread`` is the cloud's
    surface noise (m): a patch must be many times longer than it to be trusted as a sheet."""
    if seg.kind != "blade" or len(seg.points) < MIN_POINTS or not have_stems:
        return 0.0
    p = seg.points - seg.points.mean(0)
    ev = np.linalg.svd(p, compute_uv=False) ** 2 / len(p)
    extent = float(np.ptp(p @ np.linalg.svd(p, full_matrices=False)[2][0]))
    if not (max(MIN_EXTENT, NOISE_EXTENT * spread) <= extent <= MAX_EXTENT):
        return 0.0
    if extent < JUNCTION_EXTENT and seg.stem_offset < JUNCTION_OFFSET:
        return 0.0
    thickness = float(np.sqrt(ev[2] / max(ev[0], 1e-18)))
    if thickness > MAX_GLOBAL_THICKNESS:
        return 0.0
    if not seg.attached and seg.stem_distance > NEAR_STEM:
        return 0.0
    if pot_or_soil(seg.points):
        return 0.0
    s = 1.0 - thickness / MAX_GLOBAL_THICKNESS
    return float(np.clip(0.5 + 0.5 * s, 0.0, 1.0) * min(1.0, len(seg.points) / 50.0) ** 0.25)


def pot_or_soil(points: np.ndarray) -> bool:
    """Whether a sheet wraps round the plant's axis (W's z) like a pot wall or surrounds it,
    level, like the soil (see WALL_COVER, SURROUND)."""
    cover = angular_coverage(points[:, :2], np.zeros(2))
    r = np.hypot(points[:, 0], points[:, 1])
    q1, med, q3 = np.percentile(r, [25, 50, 75])
    if cover >= WALL_COVER and med >= WALL_MIN_R and q3 - q1 < WALL_IQR:
        return True
    if cover >= SURROUND and med >= WALL_MIN_R:  # a small blade may lie over the apex
        p = points - points.mean(0)
        normal = np.linalg.svd(p, full_matrices=False)[2][2]
        return bool(abs(normal[2]) >= LEVEL)
    return False
