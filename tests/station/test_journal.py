"""The journal is append-only, survives a torn last line, and replays into what a resume needs."""

import json
import os

import pytest

from station.journal import Journal, read_records, replay, sha256_file


def test_records_are_appended_in_order_and_numbered(tmp_path):
    with Journal(tmp_path) as j:
        j.append("run", run_id="x")
        j.append("transition", source="idle", dest="calibrating")
    with Journal(tmp_path) as j:  # a second session goes on numbering
        j.append("transition", source="calibrating", dest="fault")
    recs = read_records(tmp_path / "journal.jsonl")
    assert [r["seq"] for r in recs] == [0, 1, 2]
    assert [r["kind"] for r in recs] == ["run", "transition", "transition"]


def test_a_torn_last_line_is_skipped_and_the_next_record_still_parses(tmp_path):
    with Journal(tmp_path) as j:
        j.append("stage_done", stage="calibrating")
    with open(tmp_path / "journal.jsonl", "a") as f:
        f.write('{"seq": 1, "kind": "stage_do')  # what a kill -9 mid-write leaves
    with Journal(tmp_path) as j:
        j.append("stage_done", stage="scanning")
    h = replay(tmp_path)
    assert h.stages_done == ["calibrating", "scanning"]
    assert len(read_records(tmp_path / "journal.jsonl")) == 2


def test_artifacts_carry_path_and_sha256(tmp_path):
    (tmp_path / "scan").mkdir()
    img = tmp_path / "scan" / "a.png"
    img.write_bytes(b"\x89PNG fake bytes")
    with Journal(tmp_path) as j:
        rec = j.artifact(img, "scanning", stop=0)
    assert rec["path"] == "scan/a.png" and rec["sha256"] == sha256_file(img)
    assert replay(tmp_path).artifacts == {"scan/a.png": sha256_file(img)}


def test_replay_folds_faults_leaves_and_outcome(tmp_path):
    with Journal(tmp_path) as j:
        j.append("run")
        j.append("transition", source="idle", dest="scanning")
        j.append("fault", state="scanning.capturing", error="DeviceTimeout", message="m")
        j.append("transition", source="scanning", dest="fault")
        j.append("leaf_done", leaf="7", status="inspected")
    h = replay(tmp_path)
    assert h.fault["error"] == "DeviceTimeout" and h.last_state == "fault"
    assert h.leaves_done["7"]["status"] == "inspected" and h.outcome is None
    with Journal(tmp_path) as j:
        j.append("run")
        j.append("transition", source="fault", dest="scanning")
        j.append("outcome", outcome="done")
    h = replay(tmp_path)
    assert h.fault is None and h.outcome == "done" and h.sessions == 2


def test_every_record_is_on_disk_when_append_returns(tmp_path):
    j = Journal(tmp_path)
    j.append("run")
    # read through another file descriptor, without closing the writer
    fd = os.open(tmp_path / "journal.jsonl", os.O_RDONLY)
    try:
        data = os.read(fd, 1 << 16)
    finally:
        os.close(fd)
    assert json.loads(data.decode().splitlines()[0])["kind"] == "run"
    j.close()


def test_replay_of_a_directory_without_journal_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        replay(tmp_path)
