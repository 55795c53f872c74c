"""The plant frame W from the cloud: the pot by circle fits up its wall, or, with no pot in
view (a cropped scan), the base of the main stem.

Input points are metres, z up (see ``loading``).  The pot's axis is taken along z (the up
axis the operator gave); its centre comes from circle fits to horizontal slices of the wall,
its bottom from the lowest wall points (where the wall reaches its full density, if a faded
foot lies under that), its top from where the wall stops being a full ring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruction.twin.model import PotCylinder

SLICE = 0.01  # m, slice height for the wall fits
MIN_R, MAX_R = 0.02, 0.30  # m, pots we expect
RING_COVER = 0.7  # fraction of 10° sectors a slice of wall must fill
WALL_TOL = 0.008  # m, |r − R(z)| for a point to be wall (rim stands 4 mm out)
# m: the first full ring may start this far above the lowest point (a reconstruction holds
# the turntable and floaters under the pot, and its wall's lowest centimetres are thin)
FIRST_RING = 0.05


@dataclass
class PlantFrame:
    origin: np.ndarray  # (3,) the origin of W in z-up input coordinates (m)
    source: str  # "pot" or "stem_base"
    pot: PotCylinder | None
    wall: tuple[float, float] | None  # R(z) = a + b·z in W (no rim)
    soil_z: float | None  # soil surface height in W


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Algebraic (Kåsa) circle fit refined by a few Gauss–Newton steps: (centre, radius,
    rms residual)."""
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy**2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    r = float(np.sqrt(max(sol[2] + c @ c, 1e-12)))
    for _ in range(5):
        d = xy - c
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        J = np.column_stack([-d / dist[:, None], -np.ones(len(xy))])
        res = dist - r
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c, r = c + step[:2], r + float(step[2])
    res = np.linalg.norm(xy - c, axis=1) - r
    return c, abs(r), float(np.sqrt(np.mean(res**2)))


def angular_coverage(xy: np.ndarray, c: np.ndarray) -> float:
    """Share of the 36 10° sectors about ``c`` that hold a point of ``xy``."""
    ang = np.arctan2(xy[:, 1] - c[1], xy[:, 0] - c[0])
    return len(np.unique(np.floor((ang + np.pi) / (np.pi / 18)).astype(int))) / 36.0


def _ring(xy, guess_c=None, guess_r=None):
    """Circle fit to one slice's outermost ring of points, or None if it is not a ring."""
    if len(xy) < 30:
        return None
    if guess_c is not None:
        r = np.linalg.norm(xy - guess_c, axis=1)
        sel = np.abs(r - guess_r) < max(0.25 * guess_r, 0.012)
        xy = xy[sel]
        if len(xy) < 30:
            return None
    c, r, rms = fit_circle(xy)
    if not (MIN_R <= r <= MAX_R) or rms > max(0.08 * r, 0.004):
        return None
    d = np.abs(np.linalg.norm(xy - c, axis=1) - r)
    on = xy[d < WALL_TOL]
    if len(on) < 30 or angular_coverage(on, c) < RING_COVER:
        return None
    c, r, rms = fit_circle(on)
    return c, r


def fit_frame(points: np.ndarray) -> PlantFrame:
    """Find the pot and put W's origin at its bottom centre; else at the stem base."""
    if len(points) == 0:
        raise ValueError("cannot find a plant frame in an empty cloud")
    z = points[:, 2]
    z0 = float(np.quantile(z, 0.0005)) if len(z) > 2000 else float(z.min())
    slices = []
    c_prev, r_prev = None, None
    zs = z0
    while zs < z.max():
        sel = (z >= zs) & (z < zs + SLICE)
        ring = _ring(points[sel, :2], c_prev, r_prev)
        if ring is None:
            if slices:
                break
            if zs > z0 + FIRST_RING:  # no ring near the bottom: no pot in view
                break
        else:
            c_prev, r_prev = ring
            slices.append((zs + 0.5 * SLICE, c_prev, r_prev))
        zs += SLICE
    if len(slices) >= 3:
        zc = np.array([s[0] for s in slices]) - z0
        cs = np.array([s[1] for s in slices])
        rs = np.array([s[2] for s in slices])
        centre = np.median(cs, axis=0)
        body = slice(0, max(2, len(slices) - 2))  # leave out the rim slices
        b, a = np.polyfit(zc[body], rs[body], 1)
        z_bottom = _wall_bottom(points, centre, z0, a, b, float(zc[0]) - 0.5 * SLICE)
        z_bottom = _dense_bottom(points, centre, z_bottom, a + b * (z_bottom - z0), b)
        a, zc, z0 = a + b * (z_bottom - z0), zc - (z_bottom - z0), z_bottom
        top = float(_wall_top(points, centre, z0, a, b, zc[-1] + 0.5 * SLICE))
        origin = np.array([centre[0], centre[1], z0])
        pot = PotCylinder(radius_bottom=float(a), radius_top=float(a + b * top), height=top)
        return PlantFrame(origin, "pot", pot, (float(a), float(b)), None)
    lo = points[z < z0 + 0.01]
    origin = np.array([*np.median(lo[:, :2], axis=0), z0])
    return PlantFrame(origin, "stem_base", None, None, None)


def _wall_bottom(points, centre, z0, a, b, first_ring) -> float:
    """The pot's bottom: walking down from the first full ring in 2 mm steps while the
    points on the wall line still go round the pot.  Not simply the cloud's lowest point:
    a reconstruction also holds the turntable and floaters under and beside the pot."""
    p = points - [centre[0], centre[1], z0]
    r = np.hypot(p[:, 0], p[:, 1])
    zz = p[:, 2]
    on = (zz < first_ring + SLICE) & (np.abs(r - (a + b * zz)) < 0.5 * WALL_TOL)
    p, zz = p[on], zz[on]
    step = 0.002
    bottom = first_ring
    while bottom - step > -SLICE:
        sel = (zz >= bottom - step) & (zz < bottom)
        if sel.sum() < 10 or angular_coverage(p[sel, :2], np.zeros(2)) < 0.5:
            break
        bottom -= step
    if bottom <= 2 * step:  # the wall goes down to the lowest point: that is the bottom
        return z0
    sel = zz >= bottom - step  # the wall, without what lies under a gap below it
    return z0 + (float(np.quantile(zz[sel], 0.002)) if sel.sum() >= 10 else bottom)


EDGE_DENSITY = 0.7  # the wall's bottom edge: where its density reaches this share of the
# wall's own (a blurred step edge rises over a few mm; its foot is not the edge)
EDGE_BIN = 0.001  # m
EDGE_RUN = 0.005  # m the density must stay up above the edge
MAX_EDGE_LIFT = 0.012  # m the edge may lie above the wall's lowest points
MIN_EDGE_LIFT = 0.002  # m: a smaller lift is the wall's own noise (a sampled wall: ≤ 1 mm)


def _dense_bottom(points, centre, z_b, a, b) -> float:
    """The pot's bottom edge where the wall's point density (per mm of height, on the wall
    line) first reaches EDGE_DENSITY of its level 1–3 cm above the lowest wall points and
    stays there for EDGE_RUN.  Why: a reconstruction's wall fades out over 5–9 mm below the
    true bottom (its Gaussians bleed past the edge; the turntable is not in its masks), so
    the lowest wall points lie that far under the table; a scanned or sampled wall rises to
    its full density within its noise (≤ 1 mm), and the bottom stays where it was."""
    p = points - [centre[0], centre[1], z_b]
    r = np.hypot(p[:, 0], p[:, 1])
    zz = p[:, 2]
    on = np.abs(r - (a + b * zz)) < 0.5 * WALL_TOL
    edges = np.arange(-0.002, 0.03 + EDGE_BIN / 2, EDGE_BIN)
    h, _ = np.histogram(zz[on], bins=edges)
    lo = edges[:-1]
    level = float(np.median(h[(lo >= 0.01) & (lo < 0.03)]))
    if level < 20:
        return z_b
    run = int(round(EDGE_RUN / EDGE_BIN))
    ok = h >= EDGE_DENSITY * level
    for k in range(len(h) - run):
        if lo[k] > MAX_EDGE_LIFT:
            break
        if ok[k:k + run].all():
            return z_b + float(lo[k]) if lo[k] >= MIN_EDGE_LIFT else z_b
    return z_b


def _wall_top(points, centre, z0, a, b, top_guess) -> float:
    """Highest wall point (rim included) within 2 cm above the last full ring."""
    p = points - [centre[0], centre[1], z0]
    r = np.hypot(p[:, 0], p[:, 1])
    zz = p[:, 2]
    near = (zz > top_guess - SLICE) & (zz < top_guess + 0.02)
    on = near & (np.abs(r - (a + b * zz)) < WALL_TOL)
    if not on.any():
        return top_guess
    return float(np.quantile(zz[on], 0.995))
