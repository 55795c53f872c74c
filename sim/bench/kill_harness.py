"""kill -9 at random moments, then resume: the loop shared by the station bench and the kill test.

A run is started as a subprocess; once its journal has grown past a random number of records
it gets SIGKILL (no chance to clean up), and the next session is ``resume RUN_DIR``.  Before
each resume the caller's ``snapshot`` records what was finished, so the caller can check that
nothing finished was captured, rewritten or commanded again.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from station.journal import replay
from station.scan import read_index

PASSES = {"calibrating": "calibration-pass", "scanning": "scan"}  # state → scan folder


def journal_lines(run_dir: Path) -> int:
    """Records in the run's journal so far (a torn last line counts once it ends)."""
    try:
        return (Path(run_dir) / "journal.jsonl").read_bytes().count(b"\n")
    except FileNotFoundError:
        return 0


def finished_views(run_dir: Path) -> dict:
    """(pass, stop, eye) → (sha256, inode, mtime_ns) of every indexed view on disk."""
    out = {}
    for name in PASSES.values():
        d = Path(run_dir) / name
        for v in read_index(d):
            p = d / v.file
            if p.exists():
                st = p.stat()
                out[(name, v.stop, v.eye)] = (v.sha256, st.st_ino, st.st_mtime_ns)
    return out


@dataclass
class KillTrials:
    killed: int = 0
    kill_at_records: list[int] = field(default_factory=list)
    snapshots: list = field(default_factory=list)  # snapshot(run_dir) before each resume
    ended_in_fault: bool = False  # a session ended in fault by itself (reported, not looped)


def kill_and_resume(launch: Callable[..., subprocess.Popen], run_args: list, run_dir: Path, *,
                    kills: int, total_records: int, rng: random.Random,
                    snapshot: Callable[[Path], object]) -> KillTrials:
    """Start ``launch(*run_args)``, kill it ``kills`` times at random moments, resuming between.

    ``total_records`` is the length of an uninterrupted run's journal: the kill moments are
    spread over it.  Returns with the run either done, killed ``kills`` times and not yet
    finished (the caller resumes it to the end), or ended in fault by itself.
    """
    out = KillTrials()
    args = list(run_args)
    for _ in range(3 * kills):
        if out.killed >= kills:
            break
        p = launch(*args)
        target = journal_lines(run_dir) + rng.randrange(2, max(3, 2 * total_records
                                                             // (kills + 2)))
        while p.poll() is None and journal_lines(run_dir) < target:
            time.sleep(rng.uniform(0.001, 0.02))
        ended_itself = p.poll() is not None
        if not ended_itself:
            os.kill(p.pid, signal.SIGKILL)
            out.killed += 1
            out.kill_at_records.append(journal_lines(run_dir))
        p.communicate()
        if not (run_dir / "recipe.yaml").exists():
            continue  # killed before the run directory was made: start it again
        args = ["resume", run_dir, "--quiet"]
        if not (run_dir / "journal.jsonl").exists():
            continue
        outcome = replay(run_dir).outcome
        if outcome == "done":
            break
        if ended_itself and outcome == "fault":
            out.ended_in_fault = True
            break
        out.snapshots.append(snapshot(run_dir))
    return out
