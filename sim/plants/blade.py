"""A leaf blade in its own frame: flat outline bent along and across the midrib.

Local frame: origin at the blade base (where the petiole meets the midrib), x along the
midrib's starting direction, z out of the top side.  Bending is given as *angles* (the
midrib's total turn, the cup at the widest half-width), so scaling a blade scales it exactly:
that is how the blade is brought to its target area without disturbing ``uv``.  The midrib
maps isometrically (its 3D arc length is the flat length); across it the curl is a cylinder,
also isometric; only their product stretches u by ``1 + z·ψ'`` (a few per cent at the edge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.plants.model import Mesh
from sim.plants.shapes import flat_blade, random_outline

TRI_AREA = 7e-6  # m² per triangle aimed for (edges ≈ 4 mm); the count is kept within TRI_RANGE
TRI_RANGE = (200, 600)


@dataclass
class Blade:
    """A bent blade in its local frame, scaled to its target area."""

    mesh: Mesh  # local frame, uv exact flat coordinates
    shape: str
    length: float  # midrib arc length = flat length
    width: float  # widest flat extent across the midrib
    tip: int  # vertex index of the tip (u = length, v = 0)
    midrib: np.ndarray  # vertex indices on the midrib from base to tip


def _bend(uv: np.ndarray, length: float, half_width: float, droop: float, droop_power: float,
          curl: float) -> np.ndarray:
    """Map flat (u, v) to 3D: midrib turned by ``droop`` rad at the tip, cupped by ``curl``."""
    u, v = uv[:, 0], uv[:, 1]
    kappa = curl / half_width
    if abs(kappa) < 1e-9:
        y, zc = v, 0.5 * kappa * v * v
    else:
        y, zc = np.sin(kappa * v) / kappa, (1 - np.cos(kappa * v)) / kappa

    def psi(s):
        return droop * (np.clip(s, 0.0, None) / length) ** droop_power

    grid = np.linspace(min(u.min(), 0.0), length, 1025)
    tx, tz = np.cos(psi(grid)), -np.sin(psi(grid))
    cx = np.concatenate([[0.0], np.cumsum(0.5 * (tx[1:] + tx[:-1]) * np.diff(grid))])
    cz = np.concatenate([[0.0], np.cumsum(0.5 * (tz[1:] + tz[:-1]) * np.diff(grid))])
    cx -= np.interp(0.0, grid, cx)
    cz -= np.interp(0.0, grid, cz)
    mx, mz = np.interp(u, grid, cx), np.interp(u, grid, cz)
    p = psi(u)
    return np.stack([mx + zc * np.sin(p), y, mz + zc * np.cos(p)], 1)


def make_blade(shape: str, area: float, aspect: float, droop: float, curl: float,
               rng: np.random.Generator, asymmetry: float = 0.0) -> Blade:
    """A ``shape`` blade of exactly ``area`` m² (3D mesh area), bent by ``droop``/``curl``."""
    outline = random_outline(shape, aspect, rng)
    length = np.sqrt(area / outline.unit_area())
    n_tri = np.clip(area / TRI_AREA, *TRI_RANGE)
    edge = np.sqrt(4 * area / (np.sqrt(3) * n_tri)) * 1.05  # rows round up: ~10 % more triangles
    uv, faces = flat_blade(outline, length, edge)
    if asymmetry:
        uv[:, 1] *= np.where(uv[:, 1] > 0, 1 + asymmetry, 1 - asymmetry)
    half = 0.5 * (uv[:, 1].max() - uv[:, 1].min())
    verts = _bend(uv, length, half, droop, rng.uniform(1.3, 2.0), curl)
    s = np.sqrt(area / Mesh(verts, faces).area())
    mesh = Mesh(verts * s, faces, uv * s)
    on_mid = (mesh.uv[:, 1] == 0.0) & (mesh.uv[:, 0] >= 0.0)
    midrib = np.nonzero(on_mid)[0]
    midrib = midrib[np.argsort(mesh.uv[midrib, 0])]
    return Blade(mesh, shape, float(length * s), float(np.ptp(mesh.uv[:, 1])), int(midrib[-1]),
                 midrib)
