"""Pot and soil points, given the fitted pot: the wall is where the radius matches the wall
fit R(z); the soil is the dense horizontal layer inside the rim."""

from __future__ import annotations

import numpy as np

from reconstruction.twin.frame import WALL_TOL, PlantFrame

SOIL_BAND = 0.005  # m either side of the soil surface (lumps + noise)
# m: the rim band (under and over the pot's top, out of the wall)
RIM_DEPTH, RIM_UP, RIM_OUT = 0.02, 0.008, 0.012


def pot_soil_masks(p_W: np.ndarray, frame: PlantFrame) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """(pot, soil, hidden) boolean masks over ``p_W`` (points in W).  ``hidden``: inside the
    pot under the soil, where no true surface can be seen (noise)."""
    n = len(p_W)
    none = np.zeros(n, bool)
    if frame.pot is None:
        return none, none.copy(), none.copy()
    a, b = frame.wall
    h = frame.pot.height
    r = np.hypot(p_W[:, 0], p_W[:, 1])
    z = p_W[:, 2]
    R = a + b * np.clip(z, 0.0, h)
    pot = (z <= h + 0.004) & (np.abs(r - R) <= WALL_TOL) & (z >= -0.01)
    # the rim: a reconstruction's wall can sit a few mm inside its rim (thin lower wall)
    pot |= (z <= h + RIM_UP) & (z >= h - RIM_DEPTH) & (r >= R - WALL_TOL) & (r <= R + RIM_OUT)
    inside = (r < R - WALL_TOL) & (z < h) & ~pot
    soil = none.copy()
    hidden = none.copy()
    if inside.sum() >= 20:
        zi = z[inside]
        hist, edges = np.histogram(zi, bins=np.arange(zi.min(), zi.max() + 0.002, 0.002))
        zs = float(edges[np.argmax(hist)] + 0.001)
        frame.soil_z = zs
        soil = inside & (np.abs(z - zs) < SOIL_BAND)
        hidden = inside & (z < zs - SOIL_BAND)
    return pot, soil, hidden
