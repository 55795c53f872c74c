"""Stage attachment: a missing stage is a clear error; outputs appear whole or not at all."""

from types import SimpleNamespace

import pytest

from station.journal import Journal, replay
from station.stages_pipeline import StageNotBuilt, attach, staged_output


class _Run(SimpleNamespace):
    def artifact(self, path, stage, **info):
        rec = self.journal.artifact(path, stage, **info)
        self.history.artifacts[rec["path"]] = rec["sha256"]


def _run(tmp_path):
    j = Journal(tmp_path)
    return _Run(run_dir=tmp_path, journal=j, history=replay(tmp_path))


def test_a_stage_whose_code_is_missing_names_stage_and_issue():
    with pytest.raises(StageNotBuilt, match=r"stage inspecting.aligning is not built yet "
                                            r"\(issue 7\): no module plans.nosuch"):
        attach("plans.nosuch", "align", "inspecting.aligning", 7)
    with pytest.raises(StageNotBuilt, match=r"reconstruction.twin has no nosuch\(\)"):
        attach("reconstruction.twin", "nosuch", "modeling", 5)


def test_a_stage_killed_half_way_leaves_nothing_that_looks_done(tmp_path):
    run = _run(tmp_path)
    with pytest.raises(RuntimeError), staged_output(run, tmp_path / "splats", "s") as tmp:
        (tmp / "splats.ply").write_text("half")
        raise RuntimeError("killed")
    assert not (tmp_path / "splats").exists() and (tmp_path / "splats.partial").exists()
    with staged_output(run, tmp_path / "splats", "s") as tmp:  # redone from scratch
        assert not any(tmp.iterdir())
        (tmp / "splats.ply").write_text("whole")
    assert (tmp_path / "splats" / "splats.ply").read_text() == "whole"
    assert "splats/splats.ply" in replay(tmp_path).artifacts


def test_a_finished_output_is_adopted_not_recomputed(tmp_path):
    run = _run(tmp_path)
    (tmp_path / "twin").mkdir()
    (tmp_path / "twin" / "twin.json").write_text("{}")
    with staged_output(run, tmp_path / "twin", "modeling") as tmp:
        assert tmp is None
    assert (tmp_path / "twin" / "twin.json").read_text() == "{}"
    assert "twin/twin.json" in replay(tmp_path).artifacts
