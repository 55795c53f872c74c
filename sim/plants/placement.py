"""Hanging leaves on stems so each lands where its drawn targets say.

A leaf's centroid height is a target, not an outcome: for a leaf along a stem the attachment
height is solved for (centroid height minus what the petiole and blade add), for a rosette leaf
the petiole length is.  Each attempt draws an azimuth and a pitch, then walks the pitch toward
the nearest one that keeps the leaf inside the station's envelope, out of the pot and on its
target height; attempts differ in azimuth and are scored on clearance from what is placed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.plants import pot as potlib
from sim.plants.blade import Blade
from sim.plants.clearance import PointGrid, near_tubes
from sim.plants.model import PotSpec
from sim.plants.presets import PresetSpec
from sim.plants.stems import Stem
from sim.plants.tubes import bezier

R_MAX = 0.165  # m from the pot axis: the station's 0.17 m less a margin
Z_MAX = 0.545  # m above the pot bottom: the station's 0.55 m less a margin
Z_MIN = 0.008  # m: nothing hangs down onto the turntable
CLEAR = 0.003  # m between blades (vertices and face centres), and from stems / petioles
TUBE_GAP = 0.001  # m between two petioles, or a petiole and a stem (they may nearly touch)
ATTEMPTS = 14
GOLDEN = np.pi * (3 - np.sqrt(5))
PITCHES = np.deg2rad(np.arange(-70.0, 81.0, 7.5))


@dataclass
class LeafPlan:
    """One leaf: its targets and blade, then (once hung) its pose in W."""

    i: int  # draw order
    rank: int  # by target height, 0 lowest
    height: float  # target centroid height, m
    area: float  # target area, m²
    tiny: bool
    blade: Blade
    centroid_local: np.ndarray
    pose: dict | None = None
    score: float = np.inf


def rot(phi: float, alpha: float, roll: float) -> np.ndarray:
    """Leaf frame → W: roll about the midrib, pitch up by ``alpha``, turn to azimuth ``phi``."""
    cr, sr, ca, sa = np.cos(roll), np.sin(roll), np.cos(alpha), np.sin(alpha)
    cp, sp = np.cos(phi), np.sin(phi)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[ca, 0, -sa], [0, 1, 0], [sa, 0, ca]])  # x toward +z by alpha
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    return rz @ ry @ rx


def direction(phi: float, elev: float) -> np.ndarray:
    return np.array([np.cos(elev) * np.cos(phi), np.cos(elev) * np.sin(phi), np.sin(elev)])


def _azimuth(v: np.ndarray) -> float:
    return float(np.arctan2(v[1], v[0]))


class Placer:
    """Places leaves one by one, remembering blades (hash grid) and stems/petioles (samples)."""

    def __init__(self, spec: PresetSpec, pot: PotSpec, stems: list[Stem], n_leaves: int,
                 rng: Callable[..., np.random.Generator]):
        self.spec, self.pot, self.stems, self.n, self.rng = spec, pot, stems, n_leaves, rng
        self.z_soil = potlib.soil_height(pot)
        self.rosette = spec.habit == "rosette"
        self.grid = PointGrid(CLEAR)
        self.tube_c = np.zeros((0, 3))
        self.tube_r = np.zeros(0)

    def add_stem_samples(self, z_top: float) -> None:
        for st in self.stems:
            c, r = st.samples(max(st.z0 + 0.03, min(z_top, st.z_hi)))
            self.tube_c = np.concatenate([self.tube_c, c])
            self.tube_r = np.concatenate([self.tube_r, r])

    # ---- one pose -----------------------------------------------------------------------
    def _pose(self, lf: LeafPlan, stem: Stem, phi: float, alpha: float, roll: float,
              z_want: float, p: float, e_c: float, d0: np.ndarray, d_end: np.ndarray) -> dict:
        z_a = float(np.clip(z_want, stem.z_lo, stem.z_hi))
        h_dir = np.array([np.cos(phi), np.sin(phi), 0.0])
        rs = float(stem.radius(z_a))
        att = stem.centre(z_a)[0] + rs * h_dir
        base = att + p * direction(phi, e_c)
        curve = bezier(att, att + 0.35 * p * d0, base - 0.35 * p * d_end, base,
                       max(5, int(np.ceil(1.1 * p / 0.005)) + 1))
        curve = np.concatenate([(att - 0.7 * rs * h_dir)[None], curve])
        pr = self.spec.petiole_radius * (0.5 if lf.tiny else 1.0)
        verts = base + lf.blade.mesh.vertices @ rot(phi, alpha, roll).T
        return dict(stem=stem, attachment=att, base=base, verts=verts, petiole=curve,
                    petiole_r=np.linspace(pr, 0.75 * pr, len(curve)),
                    height_err=abs(z_a - z_want), exempt=0.06 if self.rosette else 0.012)

    def _penalty(self, pose: dict) -> float:
        """Envelope, pot and height misses: what a pitch change can fix."""
        pts = np.concatenate([pose["verts"], pose["petiole"]])
        rr = np.hypot(pts[:, 0], pts[:, 1])
        env = np.any((rr > R_MAX) | (pts[:, 2] > Z_MAX) | (pts[:, 2] < Z_MIN))
        return 1000.0 * env + 100.0 * self.in_pot(pts).any() + 2000.0 * pose["height_err"]

    def _try(self, lf: LeafPlan, k: int) -> dict:
        s, r = self.spec, self.rng(4, lf.i, k)
        main = self.stems[0]
        alpha0 = np.deg2rad(r.uniform(10, 50) if lf.tiny else r.uniform(*s.pitch))
        roll = np.deg2rad(r.uniform(-12, 12))
        spread = np.pi * min(1.0, k / 4) * r.uniform(-1, 1)
        phi = GOLDEN * lf.rank + r.uniform(-0.3, 0.3) + spread
        c = lf.centroid_local

        def cz(a):
            return float((rot(0.0, a, roll) @ c)[2])

        if self.rosette:
            crown = s.crown[0] + (s.crown[1] - s.crown[0]) * lf.rank / max(1, self.n - 1)
            z_nom = float(np.clip(self.z_soil + crown + r.uniform(-0.003, 0.003),
                                  main.z_lo, main.z_hi))
            rise = np.deg2rad(r.uniform(*s.petiole_rise))
            bend = np.deg2rad(r.uniform(15, 35))
            h_dir = np.array([np.cos(phi), np.sin(phi), 0.0])
            a_r = float(np.linalg.norm(main.centre(z_nom)[0, :2]))

            def pose(a):
                q = lf.blade.mesh.vertices @ rot(phi, a, roll).T
                budget = R_MAX - 0.008 - a_r - float(np.max(q @ h_dir))
                d = lf.height - z_nom - cz(a)
                e_c = max(rise, np.arctan2(d, max(budget, 1e-3))) if d > 0 else rise
                e_c = min(e_c, np.deg2rad(88))
                p = float(np.clip(d / np.sin(e_c), *s.petiole_range))
                return self._pose(lf, main, phi, a, roll, lf.height - cz(a) - p * np.sin(e_c),
                                  p, e_c, direction(phi, min(e_c + 0.2, np.deg2rad(88))),
                                  direction(phi, e_c - bend))
        else:
            frac = r.uniform(*s.petiole_frac)
            p = max(0.003, frac * lf.blade.length) if not lf.tiny else r.uniform(0.002, 0.004)
            de = np.deg2rad(r.uniform(5, 20))

            def z_want(a):
                return lf.height - p * np.sin(min(a + de, np.deg2rad(80))) - cz(a)

            stem, want0 = main, z_want(alpha0)
            if lf.tiny and len(self.stems) > 1:  # in a fork, beside the branch
                fork = min(self.stems[1:], key=lambda st: abs(st.z0 - want0))
                phi = _azimuth(fork.lean) + r.choice([-1, 1]) * r.uniform(0.5, 1.1)
            else:
                cands = [st for st in self.stems if st.z_lo <= want0 <= st.z_hi]
                stem = cands[int(r.integers(len(cands)))] if cands else main
                if stem is not main:
                    phi = _azimuth(stem.lean) + r.uniform(-1.2, 1.2) + 0.5 * spread

            def pose(a):
                e_c = min(a + de, np.deg2rad(80))
                return self._pose(lf, stem, phi, a, roll, z_want(a), p, e_c,
                                  direction(phi, min(e_c + 0.35, np.deg2rad(85))),
                                  direction(phi, a))

        best = None
        for a in [alpha0, *sorted(PITCHES, key=lambda x: abs(x - alpha0))]:
            t = pose(a)
            pen = self._penalty(t)
            if best is None or pen < best[0]:
                best = (pen, t)
            if pen == 0.0:
                break
        return best[1]

    # ---- scoring and committing ---------------------------------------------------------
    def _score(self, lf: LeafPlan, t: dict) -> tuple[float, np.ndarray, np.ndarray]:
        pts = np.concatenate([t["verts"], t["verts"][lf.blade.mesh.faces].mean(axis=1)])
        cur, pr = t["petiole"], t["petiole_r"]
        seg = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cur, axis=0), axis=1))])
        far = seg > t["exempt"]
        blade_far = np.linalg.norm(pts - t["attachment"], axis=1) > 0.01
        bad = int(self.grid.near(pts).sum())
        bad += int(near_tubes(pts[blade_far], 0.0, self.tube_c, self.tube_r, CLEAR).sum())
        bad += int(near_tubes(cur[far], pr[far], self.tube_c, self.tube_r, TUBE_GAP).sum())
        bad += self._petiole_vs_blades(cur[far], pr[far])
        return self._penalty(t) + (10.0 + 0.1 * bad) * (bad > 0), pts, far

    def _petiole_vs_blades(self, cur: np.ndarray, pr: np.ndarray) -> int:
        if not len(cur) or not len(self.grid.points):
            return 0
        pts = self.grid.points
        lo, hi = cur.min(0) - 0.01, cur.max(0) + 0.01
        box = np.all((pts > lo) & (pts < hi), axis=1)
        return int(near_tubes(pts[box], 0.0, cur, pr, CLEAR).sum())

    def in_pot(self, pts: np.ndarray) -> np.ndarray:
        """Points inside the pot wall or rim (with a margin), or under the soil."""
        r = np.hypot(pts[:, 0], pts[:, 1])
        z = pts[:, 2]
        r_out = potlib.outer_radius(self.pot, z)
        wall = ((r > r_out - potlib.WALL - 0.003) & (r < r_out + 0.004)
                & (z < self.pot.height + 0.004))
        under = (r < r_out) & (z < self.z_soil + 0.002)
        return wall | under

    def hang(self, lf: LeafPlan) -> None:
        """Try up to ATTEMPTS poses, keep the best (the first clean one), and remember it."""
        best = None
        for k in range(ATTEMPTS):
            t = self._try(lf, k)
            score, pts, far = self._score(lf, t)
            if best is None or score < best[0]:
                best = (score, t, pts, far)
            if score == 0.0:
                break
        score, t, pts, far = best
        lf.score, lf.pose = float(score), t
        t["stem"].leaves.append(float(t["attachment"][2]))
        self.grid.add(pts)
        self.tube_c = np.concatenate([self.tube_c, t["petiole"][far]])
        self.tube_r = np.concatenate([self.tube_r, t["petiole_r"][far]])
