"""The run journal: ``runs/<run-id>/journal.jsonl``, append-only and fsync'd.

Every transition, device command and artifact (path + sha256) is one JSON line, written and
synced before the run goes on, so after a crash or ``kill -9`` the journal says exactly what
was finished.  :func:`replay` turns it back into what a resumed run needs to know.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

JOURNAL = "journal.jsonl"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class Journal:
    """Append records to ``run_dir/journal.jsonl``; each one is on disk when append returns."""

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / JOURNAL
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._seq = len(read_records(self.path))
        self._f = open(self.path, "a", encoding="utf-8")
        self._repair_torn_tail()

    def _repair_torn_tail(self) -> None:
        """A kill mid-line leaves a line without its newline: end it so the next record parses."""
        if self.path.stat().st_size:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                if f.read(1) != b"\n":
                    self._f.write("\n")
                    self._sync()

    def _sync(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, kind: str, **fields) -> dict:
        rec = {"seq": self._seq, "t": round(time.time(), 6), "kind": kind, **fields}
        self._f.write(json.dumps(rec, default=_jsonable, sort_keys=False) + "\n")
        self._sync()
        self._seq += 1
        return rec

    def artifact(self, path: str | Path, stage: str, **fields) -> dict:
        """Record a file the run produced: its path (relative to the run) and sha256."""
        p = Path(path)
        rel = p.relative_to(self.run_dir) if p.is_absolute() else p
        return self.append("artifact", stage=stage, path=str(rel),
                           sha256=sha256_file(self.run_dir / rel), **fields)

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _jsonable(o):
    try:
        import numpy as np

        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def read_records(path: str | Path) -> list[dict]:
    """Every complete record; a line torn by a kill (not valid JSON) is skipped."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    for line in p.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


@dataclass
class RunHistory:
    """What a journal says about a run: enough to resume it without redoing finished work."""

    started: dict | None = None  # the "run" record: recipe, station, run id
    stages_done: list[str] = field(default_factory=list)
    leaves_done: dict[str, dict] = field(default_factory=dict)  # leaf id → its leaf_done record
    artifacts: dict[str, str] = field(default_factory=dict)  # path → sha256 (the latest)
    last_state: str | None = None
    fault: dict | None = None  # the last fault, if no transition left the fault state since
    outcome: str | None = None  # "done", "aborted", or None while unfinished
    sessions: int = 0  # how many processes have run it (1 + resumes)
    records: int = 0


def replay(path: str | Path) -> RunHistory:
    """Fold the journal at ``path`` (a run directory or the journal file) into a history."""
    p = Path(path)
    if p.is_dir():
        p = p / JOURNAL
    if not p.exists():
        raise FileNotFoundError(f"no journal at {p}: not a run directory")
    h = RunHistory()
    for rec in read_records(p):
        h.records += 1
        kind = rec.get("kind")
        if kind == "run":
            h.started = h.started or rec
            h.sessions += 1
        elif kind == "transition":
            h.last_state = rec.get("dest")
            if rec.get("dest") != "fault":
                h.fault = None
        elif kind == "fault":
            h.fault = rec
        elif kind == "stage_done" and rec.get("stage") not in h.stages_done:
            h.stages_done.append(rec["stage"])
        elif kind == "leaf_done":
            h.leaves_done[str(rec["leaf"])] = rec
        elif kind == "artifact":
            h.artifacts[rec["path"]] = rec["sha256"]
        elif kind == "outcome":
            h.outcome = rec.get("outcome")
    return h
