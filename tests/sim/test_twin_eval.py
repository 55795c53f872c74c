"""End to end on a simulated plant: sample, analyze, write, read back, score."""

import json

import jsonschema
import numpy as np
import pytest

from reconstruction.twin import analyze, load_twin
from reconstruction.twin.ply import write_ply
from reconstruction.twin.schema import TWIN_SCHEMA
from sim.plants.generator import build_plant
from sim.twin_eval import evaluate, match_leaves, sample_cloud


@pytest.fixture(scope="module")
def croton(tmp_path_factory):
    d = tmp_path_factory.mktemp("croton")
    p = build_plant("croton")
    s = sample_cloud(p, density=5e5, seed=1)
    f = d / "croton.ply"
    write_ply(f, s.points * 1000.0, s.colors)  # in millimetres
    tw = analyze(f, d / "twin", units="mm")
    return p, s, tw, d


def test_sampled_cloud_has_truth_per_point_and_hides_the_pot_bottom():
    p = build_plant("croton")
    s = sample_cloud(p, density=2e5, seed=0)
    assert len(s.points) == len(s.truth) == len(s.colors)
    pot = s.points[s.truth == 1]
    assert (pot[:, 2] > 0.002).mean() > 0.98  # bottom face not seen (only noise below)
    ids = {lf.leaf_id for lf in p.leaves}
    assert ids <= set(np.unique(s.truth))


def test_analyze_finds_and_measures_the_croton_leaves(croton):
    p, s, tw, _ = croton
    ev = evaluate(p, s.truth, tw)
    assert ev["true_leaves"] == 9
    assert ev["segmented"] >= 8 and ev["detected"] >= 8
    assert ev["false_detections"] <= 1
    assert ev["length_mae"] < 0.6 and ev["width_mae"] < 0.4 and ev["area_mre_pct"] < 10
    assert ev["height_mae"] < 0.3
    assert tw.frame_source == "pot"
    pot = tw.pot()
    assert abs(pot.cylinder.height - p.pot.height) < 0.003
    assert abs(pot.cylinder.radius_top - p.pot.radius_top) < 0.003


def test_twin_files_validate_and_read_back(croton):
    _, s, tw, d = croton
    doc = json.loads((d / "twin" / "twin.json").read_text())
    jsonschema.validate(doc, TWIN_SCHEMA)
    back = load_twin(d / "twin")
    assert [c.id for c in back.components] == list(range(1, len(tw.components) + 1))
    assert (back.labels == tw.labels).all() and len(back.labels) == len(s.points)
    for a, b in zip(tw.components, back.components, strict=True):
        assert a.cls == b.cls and a.n_points == b.n_points == len(b.points)
    leaf = back.leaves()[0]
    assert leaf.mesh is not None and len(leaf.mesh.faces) > 10
    # the shape's area is the fitted surface's (tilt-corrected plane area); the mesh's own
    # triangle area adds the residual noise's roughness, a few per cent at 1 mm
    assert 0.95 < leaf.mesh.area() / leaf.shape.area < 1.15
    stem = back.stems()[0]
    assert stem.cls == "main_stem" and len(stem.polyline.points) >= 3
    assert (stem.polyline.radius > 0).all()
    assert (d / "twin" / "table.txt").read_text().startswith("Plant")


def test_components_are_ordered_bottom_to_top(croton):
    _, _, tw, _ = croton
    order = [c.cls for c in tw.components]
    assert order[:3] == ["pot", "soil", "main_stem"]


def test_merged_leaves_count_for_neither():
    p = build_plant("croton")
    s = sample_cloud(p, density=2e5, seed=0)
    a, b = p.leaves[0].leaf_id, p.leaves[1].leaf_id
    labels = np.where(np.isin(s.truth, [a, b]), 7, -1)
    assert match_leaves(p, s.truth, labels, [7]) == {}
    labels = np.where(s.truth == a, 7, -1)
    assert list(match_leaves(p, s.truth, labels, [7])) == [a]


def test_cropped_scan_without_pot_uses_the_stem_base(tmp_path):
    p = build_plant("croton")
    s = sample_cloud(p, density=4e5, seed=2)
    keep = s.points[:, 2] > p.pot.height + 0.005  # the scan was cropped above the rim
    f = tmp_path / "cropped.xyz"
    np.savetxt(f, np.column_stack([s.points[keep], s.colors[keep] * 255]), fmt="%.5f")
    tw = analyze(f, tmp_path / "twin")
    assert tw.frame_source == "stem_base" and tw.pot() is None
    assert any("no pot" in n for n in tw.notes)
    ev = evaluate(p, s.truth[keep], tw)
    assert ev["detected"] >= 7
    # heights now count from the lowest stem point, about the pot's height above the truth's 0
    z0 = s.points[keep][:, 2].min()
    h_true = np.array([lf.height for lf in p.leaves]) - z0
    h_est = np.array([c.shape.height for c in tw.leaves()])
    assert abs(np.median(h_est) - np.median(h_true)) < 0.02


def test_cli_analyze_writes_and_refuses_to_overwrite(tmp_path, capsys):
    from station.cli import main

    p = build_plant("croton")
    s = sample_cloud(p, density=2e5, seed=3)
    f = tmp_path / "c.ply"
    write_ply(f, s.points * 100.0, s.colors)
    assert main(["analyze", str(f), "--out", str(tmp_path / "t"), "--units", "cm"]) == 0
    out = capsys.readouterr().out
    assert "Num. leaves" in out and (tmp_path / "t" / "twin.json").exists()
    assert main(["analyze", str(f), "--out", str(tmp_path / "t")]) == 2
    assert "already holds a twin" in capsys.readouterr().err
    assert main(["analyze", str(tmp_path / "missing.ply"), "--out", str(tmp_path / "u")]) == 2


def test_same_cloud_same_twin(croton):
    _, _, tw, d = croton
    again = analyze(d / "croton.ply", None, units="mm")
    assert (again.labels == tw.labels).all()
    assert [c.cls for c in again.components] == [c.cls for c in tw.components]


def test_turntable_markers_beside_the_pot_are_not_plant():
    """A reconstruction holds the turntable's markers, smeared about the table top: they must
    not become stems or leaves (nor the stem's root)."""
    from reconstruction.twin.assemble import build_twin
    from reconstruction.twin.loading import Cloud

    p = build_plant("croton")
    s = sample_cloud(p, density=2e5, seed=4)
    rng = np.random.default_rng(4)
    marks = []
    for k in range(8):  # 5.5 cm squares 16 cm out, ±4 mm thick
        a = k * np.pi / 4
        c = 0.16 * np.array([np.cos(a), np.sin(a)])
        uv = rng.uniform(-0.0275, 0.0275, (1500, 2))
        marks.append(np.c_[c + uv, rng.normal(0.0, 0.004, 1500)])
    pts = np.concatenate([s.points, *marks])
    cloud = Cloud(pts, None, np.ones(len(pts), bool), "points", np.eye(3))
    tw = build_twin(cloud)
    assert (tw.labels[len(s.points):] == -1).all()
    ev = evaluate(p, np.r_[s.truth, np.full(len(pts) - len(s.points), -1)], tw)
    assert ev["detected"] >= 8 and ev["false_detections"] <= 1


def test_a_tube_speck_apart_from_the_plant_is_not_the_stems_root():
    """The root of the plant graph is its lowest tube near the axis *in the plant's own
    piece*: a reconstruction's speck of tube lower down, touching nothing (pp-philodendron,
    alocasia), made every blade unreachable from it, so no petiole end could be told from
    a tube end at the back of a lobe, and became the main stem itself."""
    from reconstruction.twin.assemble import build_twin
    from reconstruction.twin.loading import Cloud

    p = build_plant("croton")
    s = sample_cloud(p, density=2e5, seed=4)
    rng = np.random.default_rng(4)
    t, h = rng.uniform(0, 2 * np.pi, 600), rng.uniform(0.03, 0.05, 600)
    speck = np.c_[0.075 + 0.002 * np.cos(t), 0.002 * np.sin(t), h]  # 2 cm of 2 mm tube
    pts = np.concatenate([s.points, speck])
    tw = build_twin(Cloud(pts, None, np.ones(len(pts), bool), "points", np.eye(3)))
    main = [c for c in tw.components if c.cls == "main_stem"]
    assert len(main) == 1
    assert np.hypot(*main[0].points[:, :2].T).max() < 0.03  # the real stem, on the axis
    assert main[0].points[:, 2].min() > 0.08  # at the soil, not the speck's 3–5 cm
    ev = evaluate(p, np.r_[s.truth, np.full(len(speck), -1)], tw)
    assert ev["detected"] >= 8
