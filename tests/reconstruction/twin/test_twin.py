"""Twin: PLY/text input, frame fit, leaf measures, the paper's rule, bad and non-plant input."""

import numpy as np
import pytest

from reconstruction.twin import analyze
from reconstruction.twin.detect import Segment, paper_rule
from reconstruction.twin.frame import fit_circle
from reconstruction.twin.loading import load_cloud
from reconstruction.twin.measure import measure_leaf, paper_box
from reconstruction.twin.ply import read_ply, write_ply


def test_ply_roundtrip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(0)
    p, c = rng.normal(size=(50, 3)), rng.random((50, 3))
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    write_ply(tmp_path / "a.ply", p, c, faces)
    v, f = read_ply(tmp_path / "a.ply")
    assert np.allclose(np.stack([v["x"], v["y"], v["z"]], 1), p, atol=1e-6)
    assert np.allclose(np.stack([v["red"], v["green"], v["blue"]], 1) / 255, c, atol=1 / 255)
    assert (f == faces).all()
    lines = ["ply", "format ascii 1.0", "element vertex 2", "property float x",
             "property float y", "property float z", "element face 1",
             "property list uchar int vertex_indices", "end_header", "0 0 0", "1 2 3", "3 0 1 1"]
    (tmp_path / "b.ply").write_text("\n".join(lines) + "\n")
    v, f = read_ply(tmp_path / "b.ply")
    assert v["z"].tolist() == [0.0, 3.0] and f.tolist() == [[0, 1, 1]]


def test_splats_ply_reads_centres_colour_and_drops_transparent(tmp_path):
    n = 6
    arr = np.zeros(n, dtype=[(k, "<f4") for k in ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2",
                                                   "opacity", "scale_0", "scale_1", "scale_2",
                                                   "rot_0", "rot_1", "rot_2", "rot_3"]])
    arr["x"] = np.arange(n)
    arr["f_dc_1"] = 1.0
    arr["opacity"] = [5, 5, -8, 5, -8, 5]  # sigmoid: opaque, or ≈ 0.0003
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    head += [f"property float {k}" for k in arr.dtype.names] + ["end_header"]
    f = tmp_path / "splats.ply"
    f.write_bytes(("\n".join(head) + "\n").encode() + arr.tobytes())
    c = load_cloud(f)
    assert c.kind == "splats"
    assert c.keep.tolist() == [True, True, False, True, False, True]
    assert np.allclose(c.points[:, 0], [0, 1, 3, 5])
    assert np.allclose(c.colors[0], [0.5, 0.5 + 0.28209479, 0.5], atol=1e-5)


def test_text_cloud_units_and_up_axis(tmp_path):
    f = tmp_path / "c.xyz"
    f.write_text("# x y z r g b\n1 2 3 255 0 0\n4, 5, 6, 0, 255, 0\n")
    c = load_cloud(f, units="cm", up="y")
    # y up: the input y becomes z; the frame stays right-handed
    assert np.allclose(c.points[:, 2], [0.02, 0.05])
    assert np.isclose(np.linalg.det(c.R_input_zup), 1.0)
    assert np.allclose(c.colors[0], [1, 0, 0])
    with pytest.raises(ValueError, match="--units"):
        load_cloud(f, units="inch")
    with pytest.raises(ValueError, match="--up"):
        load_cloud(f, up="w")
    (tmp_path / "bad.txt").write_text("1 2\n")
    with pytest.raises(ValueError, match="bad.txt:1"):
        load_cloud(tmp_path / "bad.txt")


def test_fit_circle_recovers_centre_and_radius():
    rng = np.random.default_rng(1)
    th = rng.uniform(0, 2 * np.pi, 500)
    xy = np.stack([0.3 + 0.07 * np.cos(th), -0.1 + 0.07 * np.sin(th)], 1)
    c, r, rms = fit_circle(xy + rng.normal(0, 0.0005, xy.shape))
    assert np.allclose(c, [0.3, -0.1], atol=5e-4) and abs(r - 0.07) < 5e-4 and rms < 1e-3


def _blade(length, width, curl_radius=None, n=5000, noise=0.0005, seed=0):
    """A lens-shaped blade (half-width w/2·(1 − (2u/L − 1)²), pointed at base and tip, area
    2/3·L·w) along x, optionally rolled about x on a cylinder of ``curl_radius``."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, length, 4 * n), rng.uniform(-width / 2, width / 2, 4 * n)
    keep = np.abs(v) <= width / 2 * (1 - (2 * u / length - 1) ** 2)
    u, v = u[keep][:n], v[keep][:n]
    if curl_radius is None:
        p = np.stack([u, v, np.zeros(len(u))], 1)
    else:
        a = v / curl_radius
        p = np.stack([u, curl_radius * np.sin(a), curl_radius * (1 - np.cos(a))], 1)
    return p + rng.normal(0, noise, p.shape)


def test_measure_flat_and_curled_blade_along_the_surface():
    L, W = 0.08, 0.04
    m = measure_leaf(_blade(L, W), np.array([0.0, 0.0, 0.0]))
    assert abs(m.length - L) < 0.003 and abs(m.width - W) < 0.002
    assert abs(m.area - 2 / 3 * L * W) / (2 / 3 * L * W) < 0.05
    assert m.direction[0] > 0.95  # base → tip
    curled = _blade(L, W, curl_radius=0.015)  # rolled by 150° at the widest
    m = measure_leaf(curled, np.array([0.0, 0.0, 0.0]))
    _, width_box, _ = paper_box(curled)
    assert abs(m.width - W) < 0.003  # along the surface
    assert width_box < 0.035  # the box reads the chord
    assert abs(m.area - 2 / 3 * L * W) / (2 / 3 * L * W) < 0.06


def test_measure_rejects_too_few_points():
    with pytest.raises(ValueError, match="at least"):
        measure_leaf(np.zeros((3, 3)), None)


def test_paper_rule_rejects_bottom_tall_and_small():
    rng = np.random.default_rng(2)

    def seg(k, z0, z1, n):
        p = rng.random((n, 3)) * [0.05, 0.05, z1 - z0] + [0, 0, z0]
        return Segment(k, p, "blade")

    segs = [seg(0, 0.00, 0.12, 500), seg(1, 0.01, 0.02, 500), seg(2, 0.02, 0.03, 500),
            seg(3, 0.10, 0.50, 500), seg(4, 0.2, 0.25, 500), seg(5, 0.3, 0.32, 50),
            seg(6, 0.35, 0.37, 200)]
    # bottom three: 0, 1, 2; two tallest: 3, 0; under 100 points: 5
    assert paper_rule(segs) == {4, 6}


@pytest.mark.parametrize("content", ["", "0.1 0.2 0.3\n", "nan nan nan\n" * 20])
def test_empty_single_or_all_nan_cloud_is_a_clear_error(tmp_path, content):
    f = tmp_path / "c.xyz"
    f.write_text(content)
    with pytest.raises(ValueError, match="finite points"):
        analyze(f, tmp_path / "out")


def test_non_plant_clouds_give_an_honest_empty_twin(tmp_path):
    rng = np.random.default_rng(3)
    box = rng.uniform(-0.1, 0.1, size=(20000, 3))  # a volume of noise
    th, ph = rng.uniform(0, 2 * np.pi, 20000), np.arccos(rng.uniform(-1, 1, 20000))
    ball = 0.1 * np.stack([np.sin(ph) * np.cos(th), np.sin(ph) * np.sin(th), np.cos(ph)], 1)
    plane = np.column_stack([rng.uniform(0, 0.3, (20000, 2)), rng.normal(0, 3e-4, 20000)])
    same = np.tile([[0.1, 0.2, 0.3]], (100, 1))  # one point, repeated
    line = np.column_stack([np.linspace(0, 0.3, 1000), np.zeros(1000), np.linspace(0, 0.3, 1000)])
    for name, pts in (("box", box), ("ball", ball), ("plane", plane), ("same", same),
                      ("line", line)):
        f = tmp_path / f"{name}.ply"
        write_ply(f, pts)
        tw = analyze(f, tmp_path / name)
        assert tw.leaves() == [], name
        assert "no leaves found" in tw.notes
        assert len(tw.labels) == len(pts)


def test_nan_rows_are_labelled_none_and_the_rest_analysed(tmp_path):
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.1, 0.1, size=(3000, 3))
    pts[::7] = np.nan
    f = tmp_path / "n.ply"
    write_ply(f, pts)
    tw = analyze(f, tmp_path / "out")
    assert len(tw.labels) == 3000
    assert (tw.labels[::7] == -1).all()
    assert (tmp_path / "out" / "labels.txt").read_text().count("\n") == 3000
