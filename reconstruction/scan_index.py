"""The scan directory as written by the scan: ``frames.jsonl`` and the images it indexes.

The station writes it (``station/scan.py``); reconstruction reads it to build capture
datasets.  The format lives here, below both, so that reading a scan needs no controller code.
A stop's views are one commit (same commit id, ``commit_size`` lines); a commit cut short by a
kill does not count, and a stop captured again supersedes its older commit whole.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

INDEX = "frames.jsonl"


@dataclass
class CapturedView:
    stop: int
    eye: str
    file: str  # relative to the scan directory
    sha256: str
    angle_commanded: float  # radians
    angle_encoder: float  # radians, the turntable's readback after settling
    exposure_s: float
    timestamp: float
    width: int
    height: int
    commit: str = ""  # the views of one stop written together share it ("" : one per line)
    commit_size: int = 0  # how many views that commit holds


def index_lines(scan_dir: Path) -> list[CapturedView]:
    p = Path(scan_dir) / INDEX
    if not p.exists():
        return []
    views = []
    for line in p.read_text().splitlines():
        try:
            views.append(CapturedView(**json.loads(line)))
        except (json.JSONDecodeError, TypeError):
            continue  # a line cut short by a kill
    return views


def read_index(scan_dir: Path, *, all_entries: bool = False) -> list[CapturedView]:
    """The views of ``scan_dir``: per stop, its newest complete commit; sorted by (stop, eye).

    A commit missing lines (a kill mid-write) does not count; a stop captured again (say its
    image went missing) is superseded whole by the newer commit, so each (stop, eye) appears
    once.  ``all_entries=True`` gives every parsed line, oldest first.
    """
    views = index_lines(scan_dir)
    if all_entries:
        return views
    groups: dict[str, list[CapturedView]] = {}
    order: list[str] = []
    for i, v in enumerate(views):
        key = v.commit or f"line-{i}"
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(v)
    latest: dict[int, dict[str, CapturedView]] = {}
    for key in order:
        g = groups[key]
        if g[0].commit and len(g) != g[0].commit_size:
            continue  # torn commit
        if g[0].commit:
            latest[g[0].stop] = {v.eye: v for v in g}
        else:  # an entry of the older one-line-per-view layout
            latest.setdefault(g[0].stop, {})[g[0].eye] = g[0]
    return sorted((v for by_eye in latest.values() for v in by_eye.values()),
                  key=lambda v: (v.stop, v.eye))


def load_view_image(scan_dir: str | Path, view: CapturedView) -> np.ndarray:
    """A captured image (RGB), checked against the hash recorded when it was taken."""
    path = Path(scan_dir) / view.file
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != view.sha256:
        raise ValueError(f"{path}: contents do not match the hash recorded at capture")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
