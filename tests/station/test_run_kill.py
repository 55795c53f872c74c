"""kill -9 at random moments, then `botanybot resume`: the run completes, nothing is lost, and
no finished view is captured again.

The run is a real subprocess of the CLI (SIGKILL: no chance to clean up).  Its pipeline
stages are the test doubles of test_run.py, so what is tested is the controller.
"""

import random
import subprocess
import sys
from pathlib import Path

import pytest

from sim.bench.kill_harness import PASSES, finished_views, journal_lines, kill_and_resume
from station.journal import read_records, replay, sha256_file
from station.scan import read_index

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
LAUNCH = ("import sys; sys.path.insert(0, {here!r}); import test_run; test_run.install_doubles(); "
          "from station.cli import main; sys.exit(main(sys.argv[1:]))")


def cli(*args) -> subprocess.Popen:
    code = LAUNCH.format(here=str(HERE))
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def run_to_end(*args, timeout=180) -> str:
    p = cli(*args)
    out, _ = p.communicate(timeout=timeout)
    assert p.returncode == 0, out.decode(errors="replace")
    return out.decode(errors="replace")


def finished_leaves(run_dir: Path) -> dict:
    """(leaf, file) → (sha256, inode, mtime_ns) of every committed attempt's files."""
    out = {}
    for p in sorted((run_dir / "inspection").glob("*/attempt-*/*")):
        if ".partial" not in str(p):
            st = p.stat()
            out[(p.parts[-3], f"{p.parts[-2]}/{p.name}")] = (sha256_file(p), st.st_ino,
                                                             st.st_mtime_ns)
    return out


INSPECT = {"inspect: false": "inspect: true", "select: none": "select: all",
           "  on_fault": "  leaf_attempts: 2\n  on_fault"}


def kill_resume_trials(tmp_path, *, stops: int, kills: int, seed: int, inspect: bool = False):
    """Kill a run ``kills`` times at random moments (resuming in between), then finish it."""
    from test_run import TINY, small_station

    rp = tmp_path / "r.yaml"
    text = TINY.format(on_fault="retry", recon_timeout=60).replace("stops: 2", f"stops: {stops}")
    for a, b in (INSPECT.items() if inspect else ()):
        text = text.replace(a, b)
    rp.write_text(text + ("coverage_threshold: 0.6\n" if inspect else ""))
    station = small_station(tmp_path)
    ref = tmp_path / "reference"
    run_to_end("run", rp, "--station", station, "--out", ref, "--quiet")
    total = journal_lines(ref)

    run_dir = tmp_path / "killed"
    args = ["run", rp, "--station", station, "--out", run_dir, "--quiet"]
    kt = kill_and_resume(cli, args, run_dir, kills=kills, total_records=total,
                         rng=random.Random(seed),
                         snapshot=lambda d: (finished_views(d), journal_lines(d),
                                             finished_leaves(d), set(replay(d).leaves_done)))
    assert not kt.ended_in_fault, read_records(run_dir / "journal.jsonl")[-3:]
    if replay(run_dir).outcome != "done":
        run_to_end("resume", run_dir, "--quiet")
    return run_dir, ref, kt.snapshots, kt.killed


def check(run_dir: Path, ref: Path, trials: list) -> None:
    h = replay(run_dir)
    assert h.outcome == "done"
    final = finished_views(run_dir)
    eyes = {e for (_, _, e) in final}
    records = read_records(run_dir / "journal.jsonl")
    final_leaves = finished_leaves(run_dir)
    for before, seq, leaves_before, leaves_done in trials:
        for key, stamp in before.items():  # every view finished before a kill: never rewritten
            assert final[key] == stamp, key
        for key, stamp in leaves_before.items():  # …nor any committed attempt of a leaf
            assert final_leaves[key] == stamp, key
        for r in records[seq:]:  # a finished leaf is never touched again
            assert not (r["kind"] == "command" and r.get("leaf") in leaves_done), r
        full = {(p, s) for (p, s, _) in before if all((p, s, e) in before for e in eyes)}
        for r in records[seq:]:  # later sessions never capture a finished stop again
            if r["kind"] == "command" and r["command"] == "capture" and \
                    r["state"].split(".")[0] in PASSES:
                assert (PASSES[r["state"].split(".")[0]], r["stop"]) not in full, r
    # the same views as the uninterrupted run (same seed: the same images), each indexed once
    ref_views = finished_views(ref)
    assert set(final) == set(ref_views)
    assert {k: v[0] for k, v in final.items()} == {k: v[0] for k, v in ref_views.items()}
    # …and the same result: the doubles' "twin" is a digest of the scan's images
    for f in ("splats/splats.ply", "twin/twin.json", "report/summary.json"):
        assert (run_dir / f).read_bytes() == (ref / f).read_bytes(), f
    # the same leaves, attempts, images and coverage as the uninterrupted run
    ref_leaves = finished_leaves(ref)
    assert {k: v[0] for k, v in final_leaves.items()} == {k: v[0] for k, v in ref_leaves.items()}
    for p in sorted(ref.glob("inspection/*/coverage.json")):
        assert (run_dir / p.relative_to(ref)).read_bytes() == p.read_bytes(), p
    assert {k: v["status"] for k, v in h.leaves_done.items()} == \
        {k: v["status"] for k, v in replay(ref).leaves_done.items()}
    for name in PASSES.values():
        idx = read_index(run_dir / name, all_entries=True)
        assert len(idx) == len({(v.stop, v.eye) for v in idx})
    assert h.stages_done == replay(ref).stages_done
    assert h.sessions >= 2


def test_kill_9_then_resume_completes_and_captures_nothing_twice(tmp_path):
    run_dir, ref, trials, killed = kill_resume_trials(tmp_path, stops=2, kills=3, seed=3,
                                                      inspect=True)
    assert killed >= 1
    check(run_dir, ref, trials)
    assert set(replay(ref).leaves_done) == {"2", "4", "6"}


@pytest.mark.slow
def test_kill_9_at_ten_random_moments(tmp_path):
    run_dir, ref, trials, killed = kill_resume_trials(tmp_path, stops=6, kills=10, seed=7,
                                                      inspect=True)
    assert killed >= 10
    check(run_dir, ref, trials)
    assert set(replay(ref).leaves_done) == {"2", "4", "6"}
