"""Render a full turntable scan on the simulated station, with its ground truth.

This is the simulator's own view of a scan — true camera poses, true masks, marker
visibility — for benchmarks, for seeding reconstruction work, and for eyes.  The
controller's scan procedure (which knows none of this) lives in ``station/``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from sim import ids
from sim.evaluate import detect_markers, marker_visibility
from sim.render.contact_sheet import contact_sheet
from sim.render.props import turntable_marker_specs
from sim.station import SimStation

# nerfstudio stores camera-to-world in the OpenGL convention (x right, y up, z back).
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class ScanView:
    stop: int
    eye: str
    angle_commanded: float
    image: np.ndarray
    T_plant_cam: np.ndarray  # truth, OpenCV convention
    mask: np.ndarray  # truth: pixels of the plant (pot, soil, stems, leaves)
    markers_visible: list[int] = field(default_factory=list)
    markers_detected: list[int] = field(default_factory=list)


@dataclass
class ScanRender:
    plant: str
    views: list[ScanView]
    render_seconds: float  # wall time of rotating + rendering every view
    sim_seconds: float  # what the scan would take on the station (simulated clock)

    @property
    def marker_stats(self) -> tuple[int, int]:
        """(visible markers found by cv2.aruco, visible markers) over all views."""
        vis = sum(len(v.markers_visible) for v in self.views)
        hit = sum(len(set(v.markers_visible) & set(v.markers_detected)) for v in self.views)
        return hit, vis


def render_scan(
    station: SimStation, *, stops: int = 24, detect: bool = True, progress: bool = True
) -> ScanRender:
    """Turn the scan turntable through ``stops`` even stops and capture every eye at each."""
    if stops < 1:
        raise ValueError(f"a scan needs at least one stop, got {stops}")
    world = station.world
    views: list[ScanView] = []
    specs = turntable_marker_specs()
    t_sim0 = world.clock.now()
    wall = 0.0
    bar = tqdm(
        total=stops * len(station.scan_eyes()),
        desc=f"render {world.plant.name}",
        unit="view",
        disable=not progress,
    )
    for k in range(stops):
        angle = 2 * np.pi * k / stops
        t0 = time.perf_counter()
        station.scan_turntable.rotate_to(angle)
        frames = [f for cam in station.stereo_cameras for f in cam.capture()]
        wall += time.perf_counter() - t0
        T_plant_world = np.linalg.inv(world.T_world_plant())
        T_world_tt = world.T_world_turntable("scan")
        for eye, frame in zip(station.scan_eyes(), frames, strict=True):
            truth = world.last_truth[eye.name]
            view = ScanView(
                k,
                eye.name,
                angle,
                frame.image,
                T_plant_world @ eye.camera.T_world_cam,
                ids.is_plant(truth.ids),
            )
            if detect:
                view.markers_visible = [
                    s.marker_id
                    for i, s in enumerate(specs)
                    if marker_visibility(s, i, T_world_tt, eye.camera, truth.ids).visible
                ]
                view.markers_detected = sorted(detect_markers(frame.image))
            views.append(view)
            bar.update()
    bar.close()
    return ScanRender(world.plant.name, views, wall, world.clock.now() - t_sim0)


def write_scan(scan: ScanRender, station: SimStation, out: Path) -> Path:
    """Images, true masks, a nerfstudio ``transforms.json`` (plant frame) and a contact sheet."""
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(parents=True, exist_ok=True)
    eyes = {e.name: e for e in station.scan_eyes()}
    frames = []
    for v in scan.views:
        stem = f"{v.eye.replace('/', '_')}_{v.stop:02d}"
        cv2.imwrite(str(out / "images" / f"{stem}.png"), cv2.cvtColor(v.image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out / "masks" / f"{stem}.png"), v.mask.astype(np.uint8) * 255)
        K = eyes[v.eye].intrinsics
        k1, k2, p1, p2, k3 = K.dist
        frames.append(
            {
                "file_path": f"images/{stem}.png",
                "mask_path": f"masks/{stem}.png",
                "transform_matrix": (v.T_plant_cam @ OPENCV_TO_OPENGL).tolist(),
                "camera_model": "OPENCV",
                "w": K.width,
                "h": K.height,
                "fl_x": K.fx,
                "fl_y": K.fy,
                "cx": K.cx,
                "cy": K.cy,
                "k1": k1,
                "k2": k2,
                "k3": k3,
                "p1": p1,
                "p2": p2,
                "eye": v.eye,
                "stop": v.stop,
                "turntable_angle": v.angle_commanded,
            }
        )
    doc = {
        "camera_model": "OPENCV",
        "frames": frames,
        "botanybot": {
            "source": "simulator ground truth",
            "plant": scan.plant,
            "frame": "plant (origin at pot bottom centre, z up), metres",
        },
    }
    (out / "transforms.json").write_text(json.dumps(doc, indent=1))
    sheet_path = out / "contact_sheet.png"
    cv2.imwrite(str(sheet_path), cv2.cvtColor(scan_contact_sheet(scan), cv2.COLOR_RGB2BGR))
    return sheet_path


def scan_contact_sheet(scan: ScanRender, stops_shown: int = 6, max_width: int = 1600,
                       columns: int | None = None) -> np.ndarray:
    """A few stops × every eye, each image turned upright (the ZEDs stand on their side)."""
    n_stops = 1 + max(v.stop for v in scan.views)
    shown = sorted({round(i * n_stops / stops_shown) % n_stops for i in range(stops_shown)})
    eyes = list(dict.fromkeys(v.eye for v in scan.views))
    by_key = {(v.stop, v.eye): v for v in scan.views}
    images, labels = [], []
    for k in shown:
        for e in eyes:
            v = by_key[(k, e)]
            images.append(np.ascontiguousarray(np.rot90(v.image, 1)))
            labels.append(f"{e} {np.rad2deg(v.angle_commanded):.0f} deg")
    columns = columns or len(eyes) * (2 if len(shown) % 2 == 0 else 1)
    return contact_sheet(images, labels, columns=columns, max_width=max_width)
