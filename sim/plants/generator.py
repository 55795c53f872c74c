"""Build a preset's plant: pot, soil, stems, petioles and blades, with exact ground truth.

Order of work, and why: the leaf heights and areas are drawn first with the paper's exact
moments (Table I); each blade is made at its exact area; then each leaf is hung so that its
centroid lands on its drawn height — the attachment height (stem habit) or the petiole
length (rosette habit) is solved for, not sampled — trying a bounded number of azimuths and
pitches until it clears the pot, the envelope and what is already placed.  Stems are trimmed
to their highest leaf last.  Every random choice comes from a generator keyed by (preset,
seed, leaf, attempt), so the same name and seed give identical arrays.
"""

from __future__ import annotations

import zlib
from dataclasses import replace

import numpy as np

from sim.plants import pot as potlib
from sim.plants.blade import Blade, make_blade
from sim.plants.model import Component, ComponentKind, LeafTruth, Material, Mesh, Plant
from sim.plants.placement import LeafPlan, Placer
from sim.plants.presets import SOIL, PresetSpec, get_preset
from sim.plants.sampling import bounded_normal, positive_skewed
from sim.plants.stems import Stem, branch, main_stem
from sim.plants.tubes import tube

H_HI = 0.44  # m, highest leaf centroid drawn: keeps the plant under the station's 0.55 m
POT_ID, SOIL_ID, MAIN_ID, SIDE_BASE, LEAF_BASE, PETIOLE_BASE = 1, 2, 3, 10, 100, 200


def build_plant(name: str, seed: int | None = None) -> Plant:
    """The plant of preset ``name`` (see ``presets.preset_names()``); ``seed`` None = the
    preset's default seed.  Deterministic: same name and seed, identical arrays."""
    spec = get_preset(name)
    return _Builder(spec, spec.default_seed if seed is None else int(seed)).build()


class _Builder:
    def __init__(self, spec: PresetSpec, seed: int):
        self.spec, self.seed = spec, seed
        self._key = [zlib.crc32(spec.name.encode()), seed & 0xFFFFFFFFFFFFFFFF]
        self.pot = replace(spec.pot)
        self.z_soil = potlib.soil_height(self.pot)

    def rng(self, *tags: int) -> np.random.Generator:
        return np.random.default_rng([*self._key, *tags])

    # ---- layout -------------------------------------------------------------------------
    def _stems(self) -> list[Stem]:
        s, r = self.spec, self.rng(1)
        rosette = s.habit == "rosette"
        z_hi = self.z_soil + s.crown[1] + 0.03 if rosette else 0.5
        stems = [main_stem(self.z_soil, s.stem_radius, r, z_hi)]
        az0 = r.uniform(0, 2 * np.pi)
        for j in range(s.side_stems):
            lo, hi = s.branch_height
            z_b = lo + (j + r.uniform(0.2, 0.8)) / s.side_stems * (hi - lo)
            az = az0 + 2 * np.pi * j / s.side_stems + r.uniform(-0.4, 0.4)
            rad = (0.75 * float(stems[0].radius(z_b)), 0.8 * s.stem_radius[1])
            stems.append(branch(stems[0], z_b, az, r.uniform(*s.side_angle),
                                min(z_b + r.uniform(0.1, 0.2), H_HI), rad, r))
        return stems

    def _targets(self, stems: list[Stem]) -> tuple[np.ndarray, np.ndarray]:
        s, r = self.spec, self.rng(2)
        if len(stems) > 1:  # tiny leaves in the forks, just above the branch points
            fixed_h = [stems[1 + k % (len(stems) - 1)].z0 + r.uniform(0.003, 0.01)
                       for k in range(s.tiny)]
        else:
            fixed_h = list(self.z_soil + r.uniform(0.012, 0.03, size=s.tiny))
        lo = self.pot.height + 0.012
        h = bounded_normal(s.n_leaves, s.height_mean, s.height_std, lo, H_HI, r, fixed_h)
        a = positive_skewed(s.n_leaves, s.area_mean, s.area_std, r,
                            r.uniform(*s.tiny_area, size=s.tiny))
        a[s.tiny:] = r.permutation(a[s.tiny:])
        return h, a

    def _blade(self, i: int, area: float, tiny: bool) -> Blade:
        s, r = self.spec, self.rng(3, i)
        w = np.array([sh[1] for sh in s.shapes])
        shape, _, a0, a1 = s.shapes[int(r.choice(len(w), p=w / w.sum()))]
        droop = r.uniform(*s.droop) * (0.3 if tiny else 1.0)
        curl = r.uniform(*s.curl) * (0.3 if tiny else 1.0)
        return make_blade(shape, area, r.uniform(a0, a1), droop, curl, r,
                          asymmetry=r.uniform(-0.06, 0.06))

    # ---- the plant ----------------------------------------------------------------------
    def build(self) -> Plant:
        s = self.spec
        stems = self._stems()
        heights, areas = self._targets(stems)
        ranks = np.argsort(np.argsort(heights, kind="stable"), kind="stable")
        leaves = []
        for i in range(s.n_leaves):
            blade = self._blade(i, float(areas[i]), i < s.tiny)
            leaves.append(LeafPlan(i, int(ranks[i]), float(heights[i]), float(areas[i]),
                                   i < s.tiny, blade, blade.mesh.area_weighted_centroid()))
        placer = Placer(s, self.pot, stems, s.n_leaves, self.rng)
        placer.add_stem_samples(max(heights) - 0.02 if s.habit == "stem" else stems[0].z_hi)
        for lf in sorted(leaves, key=lambda x: (x.tiny, -x.area, x.i)):  # big ones first
            placer.hang(lf)
        return self._assemble(stems, leaves)

    def _assemble(self, stems: list[Stem], leaves: list[LeafPlan]) -> Plant:
        s = self.spec
        plain = dict(kind="plain", specular=0.05)
        comps = [
            Component(POT_ID, ComponentKind.POT, "pot", potlib.pot_mesh(self.pot),
                      Material(color=s.pot_color, noise=0.05, specular=s.pot_specular,
                               pattern_seed=self.seed * 1000 + POT_ID, kind="plain")),
            Component(SOIL_ID, ComponentKind.SOIL, "soil",
                      potlib.soil_mesh(self.pot, self.rng(5)),
                      Material(color=SOIL, noise=0.15, specular=0.01,
                               pattern_seed=self.seed * 1000 + SOIL_ID, kind="plain")),
        ]
        for j, st in enumerate(stems):
            cid = MAIN_ID if j == 0 else SIDE_BASE + j - 1
            kind = ComponentKind.MAIN_STEM if j == 0 else ComponentKind.SIDE_STEM
            name = "main stem" if j == 0 else f"side stem {j}"
            comps.append(Component(cid, kind, name, st.mesh(10 if j == 0 else 8),
                                   Material(color=s.stem_color, pattern_seed=self.seed * 1000
                                            + cid, **plain)))
        order = sorted(leaves, key=lambda x: (float(x.pose["attachment"][2]), x.i))
        truths = []
        for idx, lf in enumerate(order):
            leaf_id, pet_id = LEAF_BASE + idx, PETIOLE_BASE + idx
            r = self.rng(6, lf.i)
            pose = lf.pose
            blade = Mesh(pose["verts"], lf.blade.mesh.faces.copy(), lf.blade.mesh.uv.copy())
            comps.append(Component(pet_id, ComponentKind.PETIOLE, f"petiole {idx}",
                                   tube(pose["petiole"], pose["petiole_r"], 6),
                                   Material(color=s.stem_color, pattern_seed=self.seed * 1000
                                            + pet_id, **plain), leaf_id=leaf_id))
            comps.append(Component(leaf_id, ComponentKind.LEAF, f"leaf {idx}", blade,
                                   self._leaf_material(r, leaf_id), leaf_id=leaf_id))
            truths.append(self._truth(lf, idx, leaf_id, pet_id, blade, r))
        meta = dict(preset=s.name, habit=s.habit,
                    target_heights=[lf.height for lf in order],
                    target_areas=[lf.area for lf in order],
                    tiny_leaf_ids=[LEAF_BASE + k for k, lf in enumerate(order) if lf.tiny],
                    placement_scores=[lf.score for lf in order],
                    unresolved_leaves=sum(lf.score > 0 for lf in order))
        return Plant(s.name, s.species, self.seed, comps, truths, self.pot,
                     potlib.pot_tags(self.pot), meta)

    def _leaf_material(self, r: np.random.Generator, leaf_id: int) -> Material:
        s = self.spec

        def jit(c, amt=0.06):
            return tuple(float(np.clip(v * r.uniform(1 - amt, 1 + amt), 0, 1)) for v in c)

        var = float(s.variegation * r.uniform(0.7, 1.3)) if s.variegation else 0.0
        return Material(kind="leaf", color=jit(s.leaf_top), back_color=jit(s.leaf_back),
                        vein_color=s.vein, variegation_color=s.variegation_color,
                        variegation=var, noise=0.04, specular=s.leaf_specular,
                        pattern_seed=self.seed * 1000 + leaf_id)

    def _truth(self, lf: LeafPlan, idx: int, leaf_id: int, pet_id: int, blade: Mesh,
               r: np.random.Generator) -> LeafTruth:
        s = self.spec
        t = blade.triangles()
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]).sum(0)
        centroid = blade.area_weighted_centroid()
        att, base = lf.pose["attachment"], lf.pose["base"]
        tip = blade.vertices[lf.blade.tip]
        principal = (tip - base) / np.linalg.norm(tip - base)
        ph = principal[:2]
        if np.linalg.norm(ph) < 0.1:  # near-vertical leaf: use where its tip is from the hinge
            ph = (tip - att)[:2]
        ph = ph / np.linalg.norm(ph)
        axis = np.array([ph[1], -ph[0], 0.0])
        if np.cross(axis, tip - att)[2] < 0:  # tip on the stem's side: lift = -
            axis = -axis
        area = blade.area()
        return LeafTruth(
            leaf_id=leaf_id, index=idx, petiole_id=pet_id, attachment=att.copy(),
            hinge_axis=axis, blade_base=base.copy(), centroid=centroid,
            normal=cr / np.linalg.norm(cr), principal_axis=principal, length=lf.blade.length,
            width=lf.blade.width, area=area, height=float(centroid[2]), shape=lf.blade.shape,
            break_angle=float(np.deg2rad(s.break_angle + r.uniform(-5, 5))),
            stiffness=float(s.stiffness * (area / 30e-4) ** 0.75 * r.uniform(0.85, 1.15)))
