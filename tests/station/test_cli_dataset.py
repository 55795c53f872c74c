"""`botanybot dataset check` and `botanybot dataset import {nerfstudio,colmap}`."""

import json
import shutil
from pathlib import Path

import numpy as np

from drivers.interfaces import CameraIntrinsics
from reconstruction.dataset import CaptureDataset, CaptureFrame, read_dataset, write_dataset
from station.cli import main

COLMAP = Path(__file__).parents[1] / "reconstruction" / "fixtures" / "colmap_tiny"


def _written(root, n=2):
    rng = np.random.default_rng(0)
    K = CameraIntrinsics(16, 12, 20.0, 21.0, 8.1, 5.9)
    frames = [CaptureFrame(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), K, np.eye(4),
                           rng.random((12, 16)) > 0.5, name=f"v{i}") for i in range(n)]
    write_dataset(CaptureDataset(frames), root)
    return root


def test_check_ok_and_problems_named(tmp_path, capsys):
    root = _written(tmp_path / "ds")
    assert main(["dataset", "check", str(root)]) == 0
    assert "ok, 2 frames" in capsys.readouterr().out
    (root / "images" / "v1.png").unlink()
    (root / "masks" / "v0.png").write_bytes(b"not a png")
    assert main(["dataset", "check", str(root)]) == 1
    out = capsys.readouterr().out
    assert "frame 1" in out and "missing image" in out
    assert "frame 0" in out and "unreadable or corrupt mask" in out
    assert main(["dataset", "check", str(tmp_path / "none")]) == 1
    assert "missing transforms.json" in capsys.readouterr().out


def test_import_nerfstudio_and_never_overwrite(tmp_path, capsys):
    src = _written(tmp_path / "src")
    out = tmp_path / "out"
    assert main(["dataset", "import", "nerfstudio", str(src), "--out", str(out)]) == 0
    assert "2 frames written" in capsys.readouterr().out
    assert main(["dataset", "check", str(out)]) == 0
    before = (out / "transforms.json").read_text()
    assert main(["dataset", "import", "nerfstudio", str(src), "--out", str(out)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert (out / "transforms.json").read_text() == before


def test_import_colmap_project_or_model_folder(tmp_path, capsys):
    for i, src in enumerate((COLMAP, COLMAP / "sparse")):
        out = tmp_path / f"c{i}"
        assert main(["dataset", "import", "colmap", str(src), "--out", str(out),
                     "--scale", "2"]) == 0
        ds = read_dataset(out)
        assert [f.name for f in ds.frames] == ["a", "b", "c"]
        np.testing.assert_allclose(ds.frames[0].T_plant_cam[:3, 3], [0, 0, -1.0])
        assert json.loads((out / "transforms.json").read_text())["botanybot"]["source"]
    capsys.readouterr()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["dataset", "import", "colmap", str(empty), "--out", str(tmp_path / "x")]) == 2
    assert "no cameras.txt and images.txt" in capsys.readouterr().err
    proj = tmp_path / "proj"
    shutil.copytree(COLMAP, proj)
    (proj / "images" / "b.png").unlink()
    assert main(["dataset", "import", "colmap", str(proj), "--out", str(tmp_path / "y")]) == 2
    assert "image b.png: missing or unreadable" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
