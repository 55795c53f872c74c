"""Capture datasets: nerfstudio layout written → read back → identical; validation; importers."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics
from reconstruction.dataset import (
    TRANSFORMS_SCHEMA,
    CaptureDataset,
    CaptureFrame,
    DatasetError,
    import_colmap_text,
    import_nerfstudio,
    nerfstudio_to_opencv,
    opencv_to_nerfstudio,
    quat_to_rot,
    read_dataset,
    validate_dataset,
    write_dataset,
)

FIXTURES = Path(__file__).parent / "fixtures"


def _pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def _dataset(n=3, w=16, h=12):
    rng = np.random.default_rng(0)
    frames = []
    for i in range(n):
        K = CameraIntrinsics(w, h, 20.0 + i, 21.0, 8.1, 5.9, (-0.04, 0.01, 2e-4, -3e-4, -0.004))
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        mask = rng.random((h, w)) > 0.5
        frames.append(CaptureFrame(img, K, _pose(0.3 * i, [0.1 * i, -0.2, 0.3]), mask,
                                   name=f"zed-lower_left_{i:02d}", eye="zed-lower/left", stop=i,
                                   turntable_angle=0.5 * i))
    return CaptureDataset(frames, meta={"plant": "test", "frame": "plant"})


def _same(a: CaptureDataset, b: CaptureDataset):
    assert len(a) == len(b) and a.meta == b.meta
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert np.array_equal(fa.image, fb.image)
        assert np.array_equal(fa.mask, fb.mask)
        assert fa.intrinsics == fb.intrinsics
        np.testing.assert_allclose(fa.T_plant_cam, fb.T_plant_cam, atol=1e-12)
        assert (fa.name, fa.eye, fa.stop, fa.turntable_angle) == (
            fb.name, fb.eye, fb.stop, fb.turntable_angle)


def test_written_then_read_back_is_identical(tmp_path):
    ds = _dataset()
    write_dataset(ds, tmp_path / "cap")
    assert validate_dataset(tmp_path / "cap") == []
    _same(ds, read_dataset(tmp_path / "cap"))
    doc = json.loads((tmp_path / "cap" / "transforms.json").read_text())
    assert doc["camera_model"] == "OPENCV"
    f0 = doc["frames"][0]
    assert f0["file_path"] == "images/zed-lower_left_00.png"
    assert f0["mask_path"] == "masks/zed-lower_left_00.png"
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "k3", "p1", "p2"} <= set(f0)


def test_transform_matrix_is_opengl_camera_to_world():
    T = _pose(0.4, [1, 2, 3])
    M = opencv_to_nerfstudio(T)
    # OpenGL camera looks down −z: its −z axis is OpenCV's +z (viewing direction)
    np.testing.assert_allclose(-M[:3, 2], T[:3, 2])
    np.testing.assert_allclose(-M[:3, 1], T[:3, 1])
    np.testing.assert_allclose(M[:3, 3], T[:3, 3])
    np.testing.assert_allclose(nerfstudio_to_opencv(M), T)


def test_matches_the_simulators_truth_writer(tmp_path):
    """Our convention is the one sim/scan_render.py writes for truth-posed scans."""
    from sim.scan_render import OPENCV_TO_OPENGL

    T = _pose(1.0, [0.1, 0.2, 0.3])
    np.testing.assert_allclose(opencv_to_nerfstudio(T), T @ OPENCV_TO_OPENGL)


def test_refuses_to_overwrite_and_writes_nothing(tmp_path):
    ds = _dataset()
    out = tmp_path / "cap"
    (out / "images").mkdir(parents=True)
    victim = out / "images" / "zed-lower_left_01.png"
    victim.write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="refusing to overwrite"):
        write_dataset(ds, out)
    assert victim.read_bytes() == b"precious"
    assert not (out / "transforms.json").exists()
    assert not (out / "images" / "zed-lower_left_00.png").exists()


def test_non_rigid_pose_is_refused_on_write(tmp_path):
    ds = _dataset(1)
    ds.frames[0].T_plant_cam[:3, :3] *= 1.1
    with pytest.raises(DatasetError, match="frame 0.*orthonormal"):
        write_dataset(ds, tmp_path / "cap")


@pytest.fixture
def written(tmp_path):
    out = tmp_path / "cap"
    write_dataset(_dataset(), out)
    return out


def _edit(root, fn):
    p = root / "transforms.json"
    doc = json.loads(p.read_text())
    fn(doc)
    p.write_text(json.dumps(doc))


def test_missing_image(written):
    (written / "images" / "zed-lower_left_01.png").unlink()
    probs = validate_dataset(written)
    assert any("frame 1" in p and "missing image" in p for p in probs), probs
    with pytest.raises(DatasetError, match="frame 1.*missing image"):
        validate_dataset(written, raise_on_error=True)
    with pytest.raises(DatasetError):
        read_dataset(written)


def test_non_rigid_matrix(written):
    def shear(doc):
        doc["frames"][2]["transform_matrix"][0][1] += 0.2

    _edit(written, shear)
    probs = validate_dataset(written)
    assert any("frame 2" in p and "not rigid" in p for p in probs), probs


def test_image_size_mismatch(written):
    _edit(written, lambda d: d["frames"][0].update(w=99))
    probs = validate_dataset(written)
    assert any("frame 0" in p and "w×h say 99×12" in p for p in probs), probs


def test_corrupt_mask(written):
    (written / "masks" / "zed-lower_left_02.png").write_bytes(b"not a png")
    probs = validate_dataset(written)
    assert any("frame 2" in p and "corrupt mask" in p for p in probs), probs


def test_mask_size_mismatch(written):
    cv2.imwrite(str(written / "masks" / "zed-lower_left_00.png"), np.zeros((5, 5), np.uint8))
    probs = validate_dataset(written)
    assert any("frame 0" in p and "mask is 5×5" in p for p in probs), probs


def test_missing_fields(written):
    def drop(doc):
        del doc["frames"][1]["fl_x"]
        del doc["frames"][0]["transform_matrix"]

    _edit(written, drop)
    probs = validate_dataset(written)
    assert any("frame 1" in p and "fl_x" in p for p in probs), probs
    assert any("frame 0" in p and "transform_matrix" in p for p in probs), probs


def test_missing_transforms_json(tmp_path):
    assert "missing transforms.json" in validate_dataset(tmp_path)[0]


def test_schema_is_a_plain_dict_usable_by_jsonschema(written):
    import jsonschema

    jsonschema.validate(json.loads((written / "transforms.json").read_text()), TRANSFORMS_SCHEMA)


def test_import_nerfstudio_with_global_intrinsics(tmp_path):
    src = tmp_path / "ns"
    (src / "images").mkdir(parents=True)
    rng = np.random.default_rng(1)
    frames = []
    for i in range(2):
        cv2.imwrite(str(src / "images" / f"frame_{i:05d}.jpg"),
                    rng.integers(0, 256, (12, 16, 3), dtype=np.uint8))
        frames.append({"file_path": f"images/frame_{i:05d}.jpg",
                       "transform_matrix": opencv_to_nerfstudio(_pose(i, [0, 0, 1])).tolist()})
    (src / "transforms.json").write_text(json.dumps({
        "camera_model": "OPENCV", "fl_x": 20.0, "fl_y": 20.5, "cx": 8.0, "cy": 6.0,
        "w": 16, "h": 12, "k1": 0.01, "frames": frames}))
    assert validate_dataset(src) == []
    ds = import_nerfstudio(src, out=tmp_path / "ours")
    assert ds.frames[1].intrinsics == CameraIntrinsics(16, 12, 20.0, 20.5, 8.0, 6.0,
                                                       (0.01, 0, 0, 0, 0))
    np.testing.assert_allclose(ds.frames[1].T_plant_cam, _pose(1, [0, 0, 1]), atol=1e-12)
    back = read_dataset(tmp_path / "ours")
    _same(ds, back)
    assert "fl_x" in json.loads((tmp_path / "ours" / "transforms.json").read_text())["frames"][0]


def test_import_colmap_text_fixture(tmp_path):
    root = FIXTURES / "colmap_tiny"
    ds = import_colmap_text(root / "sparse", root / "images")
    assert [f.name for f in ds.frames] == ["a", "b", "c"]
    a, b, c = (f.intrinsics for f in ds.frames)
    assert a == CameraIntrinsics(8, 6, 10.0, 11.0, 4.0, 3.0)
    assert b == CameraIntrinsics(8, 6, 9.0, 9.0, 4.0, 3.0, (-0.05, 0, 0, 0, 0))
    assert c.dist == (-0.04, 0.01, 0.0002, -0.0003, 0.0)
    # image a: identity rotation, t = (0, 0, 0.5) world→camera → camera at z = −0.5
    np.testing.assert_allclose(ds.frames[0].T_plant_cam[:3, 3], [0, 0, -0.5])
    # image b: 90° about y; camera centre −Rᵀt
    R = quat_to_rot(0.7071067811865476, 0, 0.7071067811865476, 0)
    np.testing.assert_allclose(ds.frames[1].T_plant_cam[:3, :3], R.T, atol=1e-12)
    np.testing.assert_allclose(ds.frames[1].T_plant_cam[:3, 3], -R.T @ [0.1, 0, 0.5])
    out = tmp_path / "cap"
    write_dataset(ds, out)
    assert validate_dataset(out) == []
    for fa, fb in zip(ds.frames, read_dataset(out).frames, strict=True):
        np.testing.assert_allclose(fa.T_plant_cam, fb.T_plant_cam, atol=1e-12)


def test_colmap_scale_and_bad_model(tmp_path):
    root = FIXTURES / "colmap_tiny"
    ds = import_colmap_text(root / "sparse", root / "images", scale=2.0)
    np.testing.assert_allclose(ds.frames[0].T_plant_cam[:3, 3], [0, 0, -1.0])
    bad = tmp_path / "sparse"
    shutil.copytree(root / "sparse", bad)
    (bad / "cameras.txt").write_text("1 FISHEYE 8 6 1 2 3 4\n")
    with pytest.raises(DatasetError, match="unsupported COLMAP model FISHEYE"):
        import_colmap_text(bad, root / "images")
