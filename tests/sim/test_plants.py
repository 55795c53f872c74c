"""Procedural plants: the paper's numbers, exact ground truth, determinism, the station's size."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sim.plants.blade import make_blade
from sim.plants.generator import build_plant
from sim.plants.model import ComponentKind
from sim.plants.pot import outer_radius
from sim.plants.presets import PRESETS, preset_names
from sim.plants.sampling import bounded_normal, positive_skewed
from sim.plants.table import format_plant_table, plant_summary_rows

# The paper: true leaf counts (Table II denominators); leaf height cm and area cm² (Table I)
PAPER = {
    "pepper-1": (23, 25.4, 6.4, 18.4, 15.3),
    "pepper-2": (17, 25.8, 5.7, 16.1, 7.8),
    "pepper-3": (22, 31.5, 4.5, 11.2, 8.5),
    "pp-philodendron": (7, 23.3, 3.2, 46.1, 13.5),
    "alocasia": (6, 30.8, 6.9, 55.8, 35.5),
    "anthurium": (12, 27.3, 6.8, 38.2, 12.2),
    "chroma-belize": (13, 20.7, 5.0, 40.1, 21.7),
    "croton": (9, 19.7, 4.4, 27.8, 10.5),
}
SHAPES = {
    "pepper-1": {"ovate", "lanceolate"}, "pepper-2": {"ovate", "lanceolate"},
    "pepper-3": {"ovate", "lanceolate"}, "pp-philodendron": {"cordate"},
    "alocasia": {"sagittate"}, "anthurium": {"cordate"},
    "chroma-belize": {"lanceolate", "elliptic"}, "croton": {"elliptic", "lanceolate"},
}


@pytest.fixture(scope="module")
def plants():
    return {name: build_plant(name) for name in preset_names()}


def _unit(v):
    return v / np.linalg.norm(v)


def _rotate(p, origin, axis, angle):
    """Rodrigues: ``p`` turned by ``angle`` about the line through ``origin`` along ``axis``."""
    k, v = _unit(axis), p - origin
    return origin + (v * np.cos(angle) + np.cross(k, v) * np.sin(angle)
                     + k * np.dot(k, v) * (1 - np.cos(angle)))


def test_presets_are_the_papers_eight():
    assert preset_names() == list(PAPER)
    assert set(PRESETS) == set(PAPER)


@pytest.mark.parametrize("name", list(PAPER))
def test_counts_and_table_one_moments(plants, name):
    n, h_mean, h_std, a_mean, a_std = PAPER[name]
    p = plants[name]
    assert len(p.leaves) == n
    assert sum(c.kind == ComponentKind.LEAF for c in p.components) == n
    assert sum(c.kind == ComponentKind.PETIOLE for c in p.components) == n
    h = np.array([lf.height for lf in p.leaves]) * 100
    a = np.array([lf.area for lf in p.leaves]) * 1e4
    assert h.mean() == pytest.approx(h_mean, rel=0.15)
    assert a.mean() == pytest.approx(a_mean, rel=0.15)
    assert h.std() == pytest.approx(h_std, rel=0.25)
    assert a.std() == pytest.approx(a_std, rel=0.25)
    assert {lf.shape for lf in p.leaves} <= SHAPES[name]


@pytest.mark.parametrize("seed", [0, 7])
def test_moments_hold_for_other_seeds(seed):
    for name in ("pepper-1", "alocasia", "chroma-belize"):
        p = build_plant(name, seed)
        _, h_mean, _, a_mean, _ = PAPER[name]
        assert np.mean([lf.height for lf in p.leaves]) * 100 == pytest.approx(h_mean, rel=0.15)
        assert np.mean([lf.area for lf in p.leaves]) * 1e4 == pytest.approx(a_mean, rel=0.15)


def test_deterministic_given_name_and_seed():
    a, b, c = build_plant("pepper-2", 5), build_plant("pepper-2", 5), build_plant("pepper-2", 6)
    assert [x.id for x in a.components] == [x.id for x in b.components]
    for x, y in zip(a.components, b.components, strict=True):
        assert np.array_equal(x.mesh.vertices, y.mesh.vertices)
        assert np.array_equal(x.mesh.faces, y.mesh.faces)
    for x, y in zip(a.leaves, b.leaves, strict=True):
        assert np.array_equal(x.centroid, y.centroid) and x.area == y.area
    va = np.concatenate([x.mesh.vertices for x in a.components])
    vc = np.concatenate([x.mesh.vertices for x in c.components])
    assert va.shape != vc.shape or not np.array_equal(va, vc)
    default = build_plant("croton")
    assert default.seed == PRESETS["croton"].default_seed
    assert np.array_equal(default.leaves[0].centroid,
                          build_plant("croton", PRESETS["croton"].default_seed).leaves[0].centroid)


@pytest.mark.parametrize("name", list(PAPER))
def test_leaf_truth_matches_the_meshes(plants, name):
    p = plants[name]
    for lf in p.leaves:
        m = p.component(lf.leaf_id).mesh
        assert lf.area == pytest.approx(m.area(), rel=1e-12)
        np.testing.assert_allclose(lf.centroid, m.area_weighted_centroid(), atol=1e-12)
        assert lf.height == pytest.approx(lf.centroid[2], abs=1e-12)
        # midrib: uv v == 0 from the base to the tip; its polyline is the bent arc, a chord
        mid = np.nonzero((m.uv[:, 1] == 0) & (m.uv[:, 0] >= 0))[0]
        mid = mid[np.argsort(m.uv[mid, 0])]
        arc = np.linalg.norm(np.diff(m.vertices[mid], axis=0), axis=1).sum()
        assert lf.length == pytest.approx(m.uv[mid[-1], 0], rel=1e-12)
        assert arc == pytest.approx(lf.length, rel=0.01) and arc <= lf.length * (1 + 1e-9)
        assert lf.width == pytest.approx(np.ptp(m.uv[:, 1]), rel=1e-12)
        np.testing.assert_allclose(m.vertices[mid[0]], lf.blade_base, atol=1e-12)
        tip = m.vertices[mid[-1]]
        np.testing.assert_allclose(lf.principal_axis, _unit(tip - lf.blade_base), atol=1e-12)
        for v in (lf.normal, lf.principal_axis, lf.hinge_axis):
            assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-12)
        # hinge: horizontal, across the leaf's horizontal direction, a + turn lifts the tip
        assert lf.hinge_axis[2] == pytest.approx(0.0, abs=1e-12)
        ph = lf.principal_axis[:2]
        if np.linalg.norm(ph) > 0.1:
            assert abs(np.dot(lf.hinge_axis[:2], _unit(ph))) < 1e-9
        lifted = _rotate(tip, lf.attachment, lf.hinge_axis, 0.02)
        assert lifted[2] > tip[2]
        assert 0 < lf.break_angle < np.pi / 2 and lf.stiffness > 0


@pytest.mark.parametrize("name", list(PAPER))
def test_ids_kinds_and_order(plants, name):
    p = plants[name]
    ids = [c.id for c in p.components]
    assert len(set(ids)) == len(ids) and all(1 <= i <= 999 for i in ids)
    kinds = [c.kind for c in p.components]
    assert kinds.count(ComponentKind.POT) == 1 and kinds.count(ComponentKind.SOIL) == 1
    assert kinds.count(ComponentKind.MAIN_STEM) == 1
    if name.startswith("pepper"):
        assert kinds.count(ComponentKind.SIDE_STEM) >= 2
    assert [lf.index for lf in p.leaves] == list(range(len(p.leaves)))
    z = [lf.attachment[2] for lf in p.leaves]
    assert z == sorted(z)
    for lf in p.leaves:
        blade, pet = p.component(lf.leaf_id), p.component(lf.petiole_id)
        assert blade.kind == ComponentKind.LEAF and blade.leaf_id == lf.leaf_id
        assert pet.kind == ComponentKind.PETIOLE and pet.leaf_id == lf.leaf_id
        assert blade.material.kind == "leaf" and blade.material.back_color is not None
        assert pet.mesh.uv is not None and blade.mesh.uv is not None
    if name in ("pp-philodendron", "chroma-belize", "croton"):
        assert all(p.component(lf.leaf_id).material.variegation > 0 for lf in p.leaves)


@pytest.mark.parametrize("name", list(PAPER))
def test_winding_top_side_and_closed_meshes(plants, name):
    p = plants[name]
    for lf in p.leaves:
        t = p.component(lf.leaf_id).mesh.triangles()
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        assert np.mean(n @ lf.normal > 0) > 0.95
        assert 150 <= len(t) <= 700
    for c in p.components:
        if c.kind in (ComponentKind.POT, ComponentKind.MAIN_STEM, ComponentKind.SIDE_STEM,
                      ComponentKind.PETIOLE):  # closed, outward: positive enclosed volume
            t = c.mesh.triangles()
            assert np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() > 0, c.name
    soil = p.component(2).mesh.triangles()
    assert np.all(np.cross(soil[:, 1] - soil[:, 0], soil[:, 2] - soil[:, 0])[:, 2] > 0)


def test_flat_blade_faces_point_up_and_uv_is_isometric():
    for shape, aspect in [("ovate", 0.45), ("lanceolate", 0.28), ("elliptic", 0.4),
                          ("cordate", 0.62), ("sagittate", 0.56)]:
        b = make_blade(shape, 30e-4, aspect, 0.0, 0.0, np.random.default_rng(1))
        t = b.mesh.triangles()
        assert np.all(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2] > 0)
        np.testing.assert_allclose(b.mesh.vertices[:, :2], b.mesh.uv, atol=1e-12)
        assert b.mesh.area() == pytest.approx(30e-4, rel=1e-12)
        e = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2)
        assert np.percentile(e, 95) < 0.006
        if shape in ("cordate", "sagittate"):  # basal lobes reach behind the petiole
            assert b.mesh.uv[:, 0].min() < -0.1 * b.length
        # bent blade: same uv, same topology, uv still the flat lengths along the midrib
        bent = make_blade(shape, 30e-4, aspect, 0.6, 0.4, np.random.default_rng(1))
        mid = bent.midrib
        arc = np.linalg.norm(np.diff(bent.mesh.vertices[mid], axis=0), axis=1).sum()
        assert arc == pytest.approx(bent.length, rel=0.01)


@pytest.mark.parametrize("name", list(PAPER))
def test_plant_fits_the_station(plants, name):
    p = plants[name]
    v = np.concatenate([c.mesh.vertices for c in p.components])
    assert np.hypot(v[:, 0], v[:, 1]).max() <= 0.17
    assert v[:, 2].max() <= 0.55 and v[:, 2].min() >= -1e-12
    assert 0.10 <= p.pot.height <= 0.14 and 0.06 <= p.pot.radius_top <= 0.08
    pot = p.component(1).mesh.vertices
    assert pot[:, 2].min() == 0.0 and pot[:, 2].max() == pytest.approx(p.pot.height)


@pytest.mark.parametrize("name", list(PAPER))
def test_blades_keep_clear_of_each_other(plants, name):
    p = plants[name]
    assert p.meta["unresolved_leaves"] == 0
    blades = [p.component(lf.leaf_id).mesh.vertices for lf in p.leaves]
    for i in range(len(blades)):
        for j in range(i + 1, len(blades)):
            a, b = blades[i], blades[j]
            lo, hi = np.maximum(a.min(0), b.min(0)), np.minimum(a.max(0), b.max(0))
            if np.any(lo - hi > 0.003):
                continue
            d = np.linalg.norm(a[:, None] - b[None], axis=2).min()
            assert d >= 0.003 - 1e-9, (i, j, d)


def test_small_leaves_where_the_paper_lost_them(plants):
    for name in ("pepper-1", "pepper-2", "pepper-3", "chroma-belize"):
        small = [lf for lf in plants[name].leaves if lf.length <= 0.021]
        assert len(small) >= PRESETS[name].tiny >= 1


def test_break_angles_by_species(plants):
    croton = max(lf.break_angle for lf in plants["croton"].leaves)
    others = min(lf.break_angle for n, p in plants.items() if n != "croton" for lf in p.leaves)
    assert np.rad2deg(croton) <= 46 and np.rad2deg(others) >= 55


@pytest.mark.parametrize("name", list(PAPER))
def test_pot_tags(plants, name):
    p = plants[name]
    assert [m.marker_id for m in p.marker] == [20, 21, 22, 23]
    for k, m in enumerate(p.marker):
        assert (m.dictionary, m.size) == ("DICT_4X4_50", 0.04)
        R, c = m.T_parent_marker[:3, :3], m.T_parent_marker[:3, 3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        a = -np.pi / 2 + k * np.pi / 2  # tag 20 faces −y, then every quarter turn
        np.testing.assert_allclose(R[:, 2], [np.cos(a), np.sin(a), 0], atol=1e-12)  # face out
        np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-12)  # printed upright: y up
        assert abs(R[2, 0]) < 1e-12  # x horizontal
        assert c[2] == pytest.approx(0.55 * p.pot.height)
        s = m.size / 2
        for x in (-s, s):
            for y in (-s, s):
                q = R @ [x, y, 0] + c
                gap = np.hypot(q[0], q[1]) - float(outer_radius(p.pot, q[2]))
                assert gap >= 0.003 - 1e-9
        # the print (quiet zone included) stays under the rim
        assert c[2] + s * 8 / 6 < p.pot.height - 0.012


def test_unknown_preset_names_itself_and_the_valid_ones():
    with pytest.raises(ValueError, match="no-such-plant") as e:
        build_plant("no-such-plant")
    assert all(n in str(e.value) for n in PAPER)


def test_summary_table(plants):
    rows = plant_summary_rows(list(plants.values()))
    assert [r["name"] for r in rows] == list(PAPER)
    for r in rows:
        n, h_mean, _, a_mean, _ = PAPER[r["name"]]
        assert r["leaves"] == n
        assert r["height_mean_cm"] == pytest.approx(h_mean, rel=0.15)
        assert r["area_mean_cm2"] == pytest.approx(a_mean, rel=0.15)
        assert set(r) >= {"species", "height_std_cm", "area_std_cm2"}
    text = format_plant_table(rows)
    lines = text.splitlines()
    assert len(lines) == 2 + len(rows) and "pepper-1" in lines[2]
    assert len({len(line) for line in lines[:2]}) == 1  # header and rule aligned


def test_samplers_hit_their_moments():
    rng = np.random.default_rng(3)
    h = bounded_normal(9, 0.2, 0.04, 0.12, 0.4, rng, fixed=[0.11])
    assert h[0] == 0.11 and h.mean() == pytest.approx(0.2) and h.std() == pytest.approx(0.04)
    assert h[1:].min() >= 0.12 and h.max() <= 0.4
    a = positive_skewed(23, 18.4, 15.3, rng, fixed=[0.3])
    assert a.min() > 0 and a.mean() == pytest.approx(18.4) and a.std() == pytest.approx(15.3)


def test_build_is_fast():
    t = time.perf_counter()
    build_plant("pepper-1", 3)
    assert time.perf_counter() - t < 2.0  # ~0.1–0.2 s; loose for slow CI machines
