"""Stem centrelines as functions of height, so a leaf can be hung at any height first and the
stem trimmed to its highest leaf afterwards."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.plants.model import Mesh
from sim.plants.tubes import tube

TIP = 0.012  # m of stem above its highest leaf
STEP = 0.004  # m between centreline samples


@dataclass
class Stem:
    """A stem from height ``z0`` up, gently curved; ``z_lo..z_hi`` may carry leaves."""

    z0: float
    z_lo: float
    z_hi: float
    r0: float
    r1: float
    base: np.ndarray  # (3,) centreline point at z0
    lean: np.ndarray  # (2,) horizontal direction of a branch (zero for the main stem)
    reach: float  # m, lateral offset a branch tends to (λ·tan β)
    decay: float  # m, height over which a branch turns upright
    wobble: np.ndarray  # (2, 3): amplitude, angular frequency, phase for x and y
    leaves: list = field(default_factory=list)  # attachment heights placed on it

    def centre(self, z) -> np.ndarray:
        z = np.atleast_1d(np.asarray(z, dtype=np.float64))
        dz = np.clip(z - self.z0, 0.0, None)
        out = np.empty((len(z), 3))
        side = self.reach * (1 - np.exp(-dz / self.decay)) if self.reach else 0.0 * dz
        for k in range(2):
            a, w, ph = self.wobble[k]
            out[:, k] = self.base[k] + self.lean[k] * side + a * (np.sin(w * dz + ph) - np.sin(ph))
        out[:, 2] = z
        return out

    def radius(self, z) -> np.ndarray:
        t = np.clip((np.asarray(z, dtype=np.float64) - self.z0) / 0.3, 0.0, 1.0)
        return self.r0 + (self.r1 - self.r0) * t

    def samples(self, z_top: float, start: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        n = max(3, int(np.ceil((z_top - self.z0 + start) / STEP)) + 1)
        z = np.linspace(self.z0 - start, z_top, n)
        return self.centre(z), self.radius(z)

    def top(self) -> float:
        return max([self.z0 + 0.03, *[z + TIP for z in self.leaves]])

    def mesh(self, sides: int) -> Mesh:
        c, r = self.samples(self.top(), start=0.006)
        r = r * np.minimum(1.0, 0.6 + 0.4 * (self.top() - c[:, 2]) / 0.01)  # taper the tip
        return tube(c, r, sides)


def main_stem(z_soil: float, r: tuple[float, float], rng: np.random.Generator,
              z_hi: float = 0.5) -> Stem:
    lean = rng.uniform(0, 2 * np.pi)
    tilt = np.deg2rad(rng.uniform(0.0, 3.0))
    wob = np.array([[rng.uniform(0.002, 0.006), rng.uniform(8, 16), rng.uniform(0, 2 * np.pi)]
                    for _ in range(2)])
    # a slight lean: a "branch" whose upright-turning height (1 m) is far above the plant
    return Stem(z_soil, z_soil + 0.004, z_hi, r[0], r[1], np.array([0.0, 0.0, z_soil]),
                np.array([np.cos(lean), np.sin(lean)]), np.tan(tilt), 1.0, wob)


def branch(parent: Stem, z_b: float, azimuth: float, angle_deg: float, z_hi: float,
           r: tuple[float, float], rng: np.random.Generator) -> Stem:
    decay = rng.uniform(0.05, 0.08)
    wob = np.array([[rng.uniform(0.001, 0.003), rng.uniform(10, 20), rng.uniform(0, 2 * np.pi)]
                    for _ in range(2)])
    return Stem(z_b, z_b + 0.012, z_hi, r[0], r[1], parent.centre(z_b)[0],
                np.array([np.cos(azimuth), np.sin(azimuth)]),
                decay * np.tan(np.deg2rad(angle_deg)), decay, wob)
