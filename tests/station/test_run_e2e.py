"""`botanybot run ci` end to end with the real stages: calibration, dataset, splats, twin."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from station.journal import read_records, replay, sha256_file

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_ci_recipe_runs_end_to_end_on_the_simulated_station(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "station.cli", "run", "ci", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    assert "done in" in p.stdout and "twin:" in p.stdout
    assert "scanning: stop 6/6" in p.stderr  # the live progress
    h = replay(out)
    assert h.outcome == "done"
    assert h.stages_done == ["calibrating", "scanning", "reconstructing", "modeling",
                             "annotating"]
    summary = json.loads((out / "report" / "summary.json").read_text())
    twin = json.loads((out / "twin" / "twin.json").read_text())
    leaves = [c for c in twin["components"] if c["class"].startswith("leaf")]
    assert summary["leaves_found"] == len(leaves)
    assert summary["leaves_measured"] == sum(c.get("shape") is not None for c in leaves)
    assert (out / "capture" / "transforms.json").exists()
    page = (out / "report" / "index.html").read_text()
    assert "page:" in p.stdout
    assert all(f'href="#leaf-{c["id"]}"' in page for c in leaves)
    assert (out / "splats" / "splats.ply").exists()
    # every artifact the journal names is on disk with the hash it recorded
    arts = [r for r in read_records(out / "journal.jsonl") if r["kind"] == "artifact"]
    assert len(arts) >= 48 + 5
    for r in arts:
        assert sha256_file(out / r["path"]) == r["sha256"], r["path"]
