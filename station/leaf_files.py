"""What a run keeps of each inspected leaf: ``inspection/<leaf>/`` (kill -9 safe).

- ``plan.json``: the leaf's loop state (``LeafInspection.to_json()``) and which attempt it is
  ready for, rewritten (atomically) after choosing π and after each adjustment;
- ``attempt-<k>/``: what attempt k's capture wrote (before/after images …) and its
  ``result.json`` (predicted and achieved coverage, π), built in ``attempt-<k>.partial/`` and
  renamed whole, so a capture cut short leaves nothing that looks done and a committed one is
  never taken again;
- ``coverage.json``: every committed attempt, derived from those folders (so a kill between
  the rename and this file loses nothing); ``coverage`` / ``predicted`` are the last one's.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from drivers.atomic_files import fsync_write

INSPECTION = "inspection"


def leaf_dir(run_dir: Path, leaf) -> Path:
    return Path(run_dir) / INSPECTION / str(leaf)


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None


def _write(path: Path, doc: dict) -> None:
    fsync_write(path, (json.dumps(doc, indent=1, default=_plain) + "\n").encode())


def _plain(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def read_plan(run_dir: Path, leaf) -> dict | None:
    return _read(leaf_dir(run_dir, leaf) / "plan.json")


def write_plan(run_dir: Path, leaf, inspection, attempt: int) -> Path:
    p = leaf_dir(run_dir, leaf) / "plan.json"
    _write(p, {"leaf": leaf, "attempt": int(attempt), "inspection": inspection.to_json()})
    return p


def attempts(run_dir: Path, leaf) -> list[dict]:
    """The committed attempts, in order: each ``attempt-<k>/result.json`` in place."""
    d = leaf_dir(run_dir, leaf)
    out = []
    for p in d.glob("attempt-*/result.json") if d.exists() else []:
        if not p.parent.name.endswith(".partial"):
            out.append(json.loads(p.read_text()))
    return sorted(out, key=lambda a: a["attempt"])


def read_coverage(run_dir: Path, leaf, threshold: float | None = None) -> dict:
    """Every committed attempt of ``leaf``; ``coverage`` / ``predicted``: the last one's."""
    tried = attempts(run_dir, leaf)
    doc = {"leaf": leaf, "threshold": threshold, "attempts": tried}
    if tried:
        doc.update(coverage=tried[-1]["achieved"], predicted=tried[-1]["predicted"])
    return doc


def write_coverage(run_dir: Path, leaf, threshold: float) -> Path:
    """``coverage.json``: the summary of the committed attempts (derived, so rewritable)."""
    p = leaf_dir(run_dir, leaf) / "coverage.json"
    _write(p, read_coverage(run_dir, leaf, threshold))
    return p


def attempt_scratch(run_dir: Path, leaf, k: int) -> Path:
    """A fresh folder for attempt ``k``'s capture (a half-written one from a kill is dropped)."""
    tmp = leaf_dir(run_dir, leaf) / f"attempt-{k}.partial"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def commit_attempt(run_dir: Path, leaf, k: int, tmp: Path, result: dict, *,
                   threshold: float) -> dict:
    """Attempt ``k``'s result into its folder, the folder renamed into place (that rename is
    the commit), then ``coverage.json`` rewritten."""
    d = leaf_dir(run_dir, leaf)
    final = d / f"attempt-{k}"
    if final.exists():
        raise FileExistsError(f"{final}: attempt {k} of leaf {leaf} is committed already; "
                              f"a captured attempt is never overwritten")
    images = {k2: f"attempt-{k}/{v}" for k2, v in (result.get("images") or {}).items()}
    entry = {"attempt": k, "predicted": _coverage(result, "predicted"),
             "achieved": _coverage(result, "achieved"), "images": images,
             **{key: v for key, v in result.items()
                if key not in ("predicted", "achieved", "images")}}
    _write(tmp / "result.json", entry)
    os.replace(tmp, final)
    fd = os.open(d, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    write_coverage(run_dir, leaf, threshold)
    return entry


def _coverage(result: dict, key: str) -> float:
    v = result.get(key)
    if isinstance(v, dict):
        v = v.get("coverage")
    if v is None:
        raise ValueError(f"the capture returned no {key} coverage (keys: {sorted(result)})")
    return float(v)


def files_of(run_dir: Path, leaf) -> list[Path]:
    d = leaf_dir(run_dir, leaf)
    return sorted(p for p in d.rglob("*") if p.is_file() and ".partial" not in str(p)) \
        if d.exists() else []
