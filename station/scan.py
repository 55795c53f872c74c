"""The scan procedure: turn the plate stop by stop and capture every eye at each stop.

It drives the turntable and stereo cameras only through ``drivers/`` interfaces, so the same
code scans the simulated station and the real one.  Every frame is written to disk as soon as
it is taken (PNG + one JSON line), and a stop already on disk is never captured again, so a
killed scan resumes where it stopped and loses nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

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


def _eye_dir(eye: str) -> str:
    return eye.replace("/", "_")


def _fsync_write(path: Path, data: bytes) -> None:
    tmp = path.with_suffix(path.suffix + ".part")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_index(scan_dir: Path) -> list[CapturedView]:
    """The frames already captured into ``scan_dir`` (a torn last line is ignored)."""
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


def _save(scan_dir: Path, frame: Frame, stop: int, angle: float, encoder: float) -> CapturedView:
    rel = f"images/{_eye_dir(frame.camera)}/{stop:02d}.png"
    path = scan_dir / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, png = cv2.imencode(".png", cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode the image of {frame.camera} at stop {stop}")
    data = png.tobytes()
    _fsync_write(path, data)
    h, w = frame.image.shape[:2]
    return CapturedView(stop, frame.camera, rel, hashlib.sha256(data).hexdigest(), angle, encoder,
                        frame.exposure_s, frame.timestamp, w, h)


def scan(turntable: Turntable, cameras: list[StereoCamera], out: str | Path, *, stops: int = 24,
         timeout: float = 30.0, progress: bool = True) -> list[CapturedView]:
    """Capture ``stops`` evenly spaced stops × every eye into ``out``; resume what is there."""
    if stops < 1:
        raise ValueError(f"a scan needs at least one stop, got {stops}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = read_index(out)
    have = {(v.stop, v.eye) for v in done if (out / v.file).exists()}
    eyes = [e for cam in cameras for e in cam.eyes]
    todo = [k for k in range(stops) if any((k, e) not in have for e in eyes)]
    bar = tqdm(total=stops, initial=stops - len(todo), desc="scan", unit="stop",
               disable=not progress)
    with open(out / INDEX, "a") as index:
        for k in todo:
            angle = 2 * np.pi * k / stops
            encoder = turntable.rotate_to(angle, timeout=timeout)
            for cam in cameras:
                for frame in cam.capture():
                    if (k, frame.camera) in have:
                        continue
                    view = _save(out, frame, k, angle, encoder)
                    index.write(json.dumps(asdict(view)) + "\n")
                    index.flush()
                    os.fsync(index.fileno())
                    done.append(view)
            bar.set_postfix(angle=f"{np.rad2deg(encoder):.1f}°")
            bar.update()
    bar.close()
    return sorted(done, key=lambda v: (v.stop, v.eye))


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
