"""The scan procedure: turn the plate stop by stop and capture every eye at each stop.

It drives the turntable and stereo cameras only through ``drivers/`` interfaces, so the same
code scans the simulated station and the real one.  A stop is one plate pose, so its views are
committed together: every image is written (fsync'd) as it is taken, then the stop's index
lines go into ``frames.jsonl`` in one synced write, tagged with a commit id and size.  A stop
cut short (a fault, a kill) has no complete commit and is captured again whole, at one plate
pose; a committed stop is never captured again, and a committed image is never overwritten.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from drivers.atomic_files import fsync_write
from drivers.interfaces import Frame, StereoCamera, Turntable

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


def _eye_dir(eye: str) -> str:
    return eye.replace("/", "_")


def _lines(scan_dir: Path) -> list[CapturedView]:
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
    views = _lines(scan_dir)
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


def captured(scan_dir: Path) -> dict[tuple[int, str], CapturedView]:
    """The committed views whose image is on disk, by (stop, eye)."""
    scan_dir = Path(scan_dir)
    return {(v.stop, v.eye): v for v in read_index(scan_dir) if (scan_dir / v.file).exists()}


def stop_angle(k: int, stops: int) -> float:
    return 2 * np.pi * k / stops


def pending_stops(scan_dir: Path, stops: int, eyes: list[str]) -> list[int]:
    """Stops with at least one of ``eyes`` not committed (or its image gone), in order."""
    have = captured(scan_dir)
    return [k for k in range(stops) if any((k, e) not in have for e in eyes)]


def _torn_tail(path: Path) -> bool:
    if not path.exists() or path.stat().st_size == 0:
        return False
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) != b"\n"


def _free_name(scan_dir: Path, eye: str, stop: int, taken: set[str]) -> str:
    """images/<eye>/<stop>.png, or a suffixed name where a committed image already has it."""
    n = 0
    while True:
        rel = f"images/{_eye_dir(eye)}/{stop:02d}{f'-{n}' if n else ''}.png"
        if rel not in taken:
            return rel
        n += 1


def _save(scan_dir: Path, frame: Frame, stop: int, angle: float, encoder: float,
          rel: str) -> CapturedView:
    path = scan_dir / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode the image of {frame.camera} at stop {stop}")
    data = png.tobytes()
    fsync_write(path, data)
    h, w = frame.image.shape[:2]
    return CapturedView(stop, frame.camera, rel, hashlib.sha256(data).hexdigest(), angle, encoder,
                        frame.exposure_s, frame.timestamp, w, h)


def capture_stop(cameras: list[StereoCamera], scan_dir: Path, k: int, angle: float,
                 encoder: float, *, eyes: list[str] | None = None, capture=None,
                 on_saved=None) -> list[CapturedView]:
    """Capture stop ``k`` (every camera with a wanted eye) and commit it; nothing if committed.

    ``capture(cam)`` takes the frames (default ``cam.capture()``; a run journals it);
    ``on_saved(view)`` runs for each view once the stop is committed.
    """
    scan_dir = Path(scan_dir)
    scan_dir.mkdir(parents=True, exist_ok=True)
    have = captured(scan_dir)
    wanted = [e for cam in cameras for e in cam.eyes if eyes is None or e in eyes]
    if all((k, e) in have for e in wanted):
        return []
    taken = {v.file for v in _lines(scan_dir)}
    views = []
    for cam in cameras:
        if not any(e in wanted for e in cam.eyes):
            continue
        for frame in (capture(cam) if capture else cam.capture()):
            if frame.camera in wanted:
                rel = _free_name(scan_dir, frame.camera, k, taken)
                views.append(_save(scan_dir, frame, k, angle, encoder, rel))
    commit = uuid.uuid4().hex[:12]
    for v in views:
        v.commit, v.commit_size = commit, len(views)
    text = "".join(json.dumps(asdict(v)) + "\n" for v in views)
    if _torn_tail(scan_dir / INDEX):
        text = "\n" + text  # end the line a kill cut short, so this commit parses
    with open(scan_dir / INDEX, "a") as index:  # one write, one sync: the stop's commit
        index.write(text)
        index.flush()
        os.fsync(index.fileno())
    for v in views:
        if on_saved is not None:
            on_saved(v)
    return views


def scan(turntable: Turntable, cameras: list[StereoCamera], out: str | Path, *, stops: int = 24,
         timeout: float = 30.0, progress: bool = True) -> list[CapturedView]:
    """Capture ``stops`` evenly spaced stops × every eye into ``out``; resume what is there."""
    if stops < 1:
        raise ValueError(f"a scan needs at least one stop, got {stops}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    eyes = [e for cam in cameras for e in cam.eyes]
    todo = pending_stops(out, stops, eyes)
    bar = tqdm(total=stops, initial=stops - len(todo), desc="scan", unit="stop",
               disable=not progress)
    for k in todo:
        angle = stop_angle(k, stops)
        encoder = turntable.rotate_to(angle, timeout=timeout)
        capture_stop(cameras, out, k, angle, encoder)
        bar.set_postfix(angle=f"{np.rad2deg(encoder):.1f}°")
        bar.update()
    bar.close()
    return [v for v in read_index(out) if v.stop < stops and v.eye in eyes]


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
