"""The pot, its soil and the plant's ArUco tags, in the plant frame (z = 0 the pot bottom).

The pot is one closed surface of revolution: bottom, tapered outer wall, a rolled-out rim, the
inner wall, and a floor hidden just under the soil, so the soil disc (its own component, for
id images) never z-fights with the pot.
"""

from __future__ import annotations

import numpy as np

from sim.plants.model import MarkerGroup, MarkerSpec, Mesh, PotSpec
from sim.plants.tubes import revolve

WALL = 0.004  # m pot wall thickness
RIM_OUT = 0.004  # m the rim stands out of the wall
RIM_HEIGHT = 0.012  # m
MARKER_GAP = 0.003  # m between the pot wall and the marker's face


def outer_radius(pot: PotSpec, z) -> np.ndarray:
    """Radius of the outer wall (rim included) at height ``z``."""
    z = np.asarray(z, dtype=np.float64)
    r = pot.radius_bottom + (pot.radius_top - pot.radius_bottom) * np.clip(z / pot.height, 0, 1)
    return np.where(z >= pot.height - RIM_HEIGHT, pot.radius_top + RIM_OUT, r)


def soil_height(pot: PotSpec) -> float:
    return pot.height - pot.soil_depth


def pot_mesh(pot: PotSpec, segments: int = 72) -> Mesh:
    rb, rt, h = pot.radius_bottom, pot.radius_top, pot.height
    zr = h - RIM_HEIGHT
    r_rim = rb + (rt - rb) * zr / h
    z_floor = soil_height(pot) - 0.005
    r_floor = rb + (rt - rb) * z_floor / h - WALL
    profile = [(0.0, 0.0), (rb, 0.0), (r_rim, zr), (rt + RIM_OUT, zr), (rt + RIM_OUT, h),
               (rt - WALL, h), (r_floor, z_floor), (0.0, z_floor)]
    return revolve(np.array(profile), segments)


def soil_mesh(pot: PotSpec, rng: np.random.Generator, segments: int = 72) -> Mesh:
    """Soil top: a disc 1 mm into the inner wall, with millimetre lumps (never below the rim)."""
    zs = soil_height(pot)
    r = pot.radius_bottom + (pot.radius_top - pot.radius_bottom) * zs / pot.height - WALL + 0.001
    radii = np.linspace(r, 0.0, 7)
    mesh = revolve(np.stack([radii, np.full_like(radii, zs)], 1), segments)
    x, y = mesh.vertices[:, 0], mesh.vertices[:, 1]
    k = rng.uniform(150, 300, size=(3, 2))
    ph = rng.uniform(0, 2 * np.pi, size=3)
    lumps = sum(np.sin(k[i, 0] * x + k[i, 1] * y + ph[i]) for i in range(3)) / 3
    edge = np.clip((r - np.hypot(x, y)) / 0.01, 0.0, 1.0)  # flat where it meets the wall
    mesh.vertices[:, 2] += 0.0012 * lumps * edge
    return mesh


POT_TAG_FIRST_ID = 20
POT_TAG_COUNT = 4
POT_TAG_SIZE = 0.04  # m, black-border side
POT_TAG_HEIGHT = 0.55  # tag centre at this fraction of the pot's height


def pot_tag(pot: PotSpec, marker_id: int, yaw: float, size: float = POT_TAG_SIZE,
            dictionary: str = "DICT_4X4_50") -> MarkerSpec:
    """One tag standing upright on the pot wall, facing out along (cos yaw, sin yaw, 0) of W,
    printed upright (cv2.aruco frame: y up = +z of W, x = y × z, to a facing viewer's right);
    its centre at 55 % of the pot's height, 3 mm clear of the wall at its widest (top) edge."""
    zc = POT_TAG_HEIGHT * pot.height
    r = float(outer_radius(pot, zc + 0.5 * size))
    out = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(up, out), up, out
    T[:3, 3] = (r + MARKER_GAP) * out + zc * up
    return MarkerSpec(dictionary, int(marker_id), float(size), T)


def pot_tags(pot: PotSpec, first_id: int = POT_TAG_FIRST_ID, count: int = POT_TAG_COUNT,
             size: float = POT_TAG_SIZE, dictionary: str = "DICT_4X4_50") -> MarkerGroup:
    """``count`` tags evenly around the pot: tag k (id ``first_id + k``) faces W's
    −y rotated by 2πk/count about z, so tag ``first_id`` faces −y (the plant frame's yaw) and,
    with four, every side of the pot shows one (a view from any angle sees a tag)."""
    return MarkerGroup([
        pot_tag(pot, first_id + k, -0.5 * np.pi + 2.0 * np.pi * k / count, size, dictionary)
        for k in range(count)])
