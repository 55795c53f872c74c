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
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from drivers.atomic_files import fsync_write
from drivers.interfaces import Frame, StereoCamera, Turntable
from reconstruction.scan_index import INDEX, CapturedView, index_lines, load_view_image, read_index

__all__ = ["CapturedView", "INDEX", "captured", "capture_stop", "load_view_image",
           "pending_stops", "read_index", "scan", "stop_angle"]

def _eye_dir(eye: str) -> str:
    return eye.replace("/", "_")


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
    taken = {v.file for v in index_lines(scan_dir)}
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
