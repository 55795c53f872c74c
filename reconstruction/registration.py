"""Plant registration at the inspection station: where the plant stands for the robot.

The inspection camera sees the inspection turntable's marker ring and the pot's four tags.
Over a few plate angles θ_k (the arm parked: the turntable only turns then) it is calibrated
to the plate exactly as a scan eye is (:func:`reconstruction.calibration.calibrate_scan`: one
static pose T_cam_turntable0 and a landing error per stop), and the plant frame is fitted on the
plate from every tag detection (:func:`~reconstruction.calibration.estimate_plant_frame`).
Then, at any plate angle θ,

    T_cam_plant(θ) = T_cam_turntable0 · Rz(θ) · T_turntable_plant
    T_base_plant(θ) = T_base_cam · T_cam_plant(θ)

with T_base_cam from the hand-eye calibration (plans/hand_eye.py).  Several angles help twice:
tags hidden by leaves at one angle show at another, and the plate's axis (which T_base_plant
needs at every angle the inspection will turn to) is pinned by the ring's rotation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from drivers.interfaces import Camera, Frame, Turntable
from reconstruction.calibration import (
    CalibrationError,
    ScanCalibration,
    calibrate_scan,
    estimate_plant_frame,
    rot_z,
)
from reconstruction.marker_layout import POT_TAGS, TURNTABLE_RING, PotTags, TurntableMarkerRing


class RegistrationError(CalibrationError):
    """The plant could not be registered from what the inspection camera saw."""


DEFAULT_ANGLES = tuple(np.radians([0.0, 60.0, 120.0, 180.0, 240.0, 300.0]))


@dataclass
class PlantRegistration:
    camera: str
    T_cam_turntable0: np.ndarray  # the plate at angle 0 in the camera
    T_turntable_plant: np.ndarray  # the plant on the plate
    angles: dict  # stop → encoder angle (rad)
    stop_correction: dict  # stop → fitted landing error (rad)
    T_base_cam: np.ndarray | None = None  # from the hand-eye calibration
    calibration: ScanCalibration | None = field(default=None, repr=False)
    notes: list[str] = field(default_factory=list)

    def T_cam_plant(self, angle: float) -> np.ndarray:
        """The plant in the camera at (true) plate angle ``angle`` (rad)."""
        return self.T_cam_turntable0 @ rot_z(angle) @ self.T_turntable_plant

    def T_cam_turntable(self, angle: float) -> np.ndarray:
        return self.T_cam_turntable0 @ rot_z(angle)

    def _base(self) -> np.ndarray:
        if self.T_base_cam is None:
            raise RegistrationError("no hand-eye calibration: T_base_cam is unknown, so the "
                                    "plant cannot be placed in the robot's frame")
        return self.T_base_cam

    def T_base_plant(self, angle: float) -> np.ndarray:
        """The plant in the robot base frame at plate angle ``angle``."""
        return self._base() @ self.T_cam_plant(angle)

    def T_base_turntable(self, angle: float = 0.0) -> np.ndarray:
        """The plate (its axis is this frame's z) in the robot base frame."""
        return self._base() @ self.T_cam_turntable(angle)

    def summary(self) -> dict:
        out = {"camera": self.camera,
               "T_cam_turntable0": np.round(self.T_cam_turntable0, 7).tolist(),
               "T_turntable_plant": np.round(self.T_turntable_plant, 7).tolist(),
               "angles_rad": {str(k): v for k, v in self.angles.items()},
               "stop_correction_deg": {str(k): round(float(np.degrees(v)), 5)
                                       for k, v in self.stop_correction.items()},
               "notes": self.notes}
        if self.T_base_cam is not None:
            out["T_base_cam"] = np.round(self.T_base_cam, 7).tolist()
            out["T_base_turntable0"] = np.round(self.T_base_turntable(0.0), 7).tolist()
        if self.calibration is not None and self.calibration.plant is not None:
            out["plant_fit"] = self.calibration.plant.summary()
            out["ring_rms_px"] = round(float(self.calibration.rms_px[self.camera]), 4)
        return out

    def write(self, path: Path | str) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.summary(), indent=2) + "\n")
        return p


def register_plant(frames: dict[int, Frame], angles: dict[int, float], *,
                   T_base_cam: np.ndarray | None = None, ring: TurntableMarkerRing = TURNTABLE_RING,
                   tags: PotTags = POT_TAGS, tag_distance: float | None = None,
                   tag_height: float | None = None,
                   repeatability: float = np.radians(0.1)) -> PlantRegistration:
    """The plant's pose from the inspection camera's ``frames`` (stop → frame) taken at plate
    ``angles`` (stop → encoder angle, rad); with ``T_base_cam`` also in the robot's frame."""
    if not frames:
        raise RegistrationError("no inspection frames given")
    missing = sorted(set(frames) - set(angles))
    if missing:
        raise RegistrationError(f"stops {missing} have frames but no plate angle")
    cams = {f.camera for f in frames.values()}
    if len(cams) != 1:
        raise RegistrationError(f"registration takes one camera's frames, got {sorted(cams)}")
    cam = cams.pop()
    intr = next(iter(frames.values())).intrinsics
    if T_base_cam is not None:
        T_base_cam = np.asarray(T_base_cam, np.float64)
        if T_base_cam.shape != (4, 4) or not np.allclose(
                T_base_cam[:3, :3].T @ T_base_cam[:3, :3], np.eye(3), atol=1e-6):
            raise RegistrationError("T_base_cam must be a rigid 4×4 transform")
    try:
        calib = calibrate_scan({k: [f] for k, f in frames.items()},
                               {k: float(angles[k]) for k in frames}, {cam: intr}, ring,
                               repeatability=repeatability)
        plant = estimate_plant_frame(calib, tags=tags, tag_distance=tag_distance,
                                     tag_height=tag_height)
    except CalibrationError as e:
        raise RegistrationError(f"plant registration from {cam!r} failed: {e}") from e
    notes = list(calib.notes)
    if plant.detections_rejected:
        notes.append(f"{plant.detections_rejected} pot-tag detection(s) rejected as outliers")
    return PlantRegistration(cam, calib.T_cam_turntable0[cam], plant.T_turntable_plant,
                             dict(calib.angles), dict(calib.stop_correction), T_base_cam,
                             calib, notes)


def capture_registration_views(turntable: Turntable, camera: Camera,
                               angles=DEFAULT_ANGLES, *, rotate=None, capture=None,
                               return_to: float | None = None
                               ) -> tuple[dict[int, Frame], dict[int, float]]:
    """Turn the inspection plate through ``angles`` and capture at each (the arm must be
    parked: the turntable's interlock refuses otherwise).  ``rotate(angle)`` / ``capture()``
    replace the direct device calls (e.g. with the station's journaled bus)."""
    rotate = rotate or (lambda a: turntable.rotate_to(a))
    capture = capture or camera.capture
    if len(angles) < 1:
        raise RegistrationError("give at least one plate angle")
    frames, enc = {}, {}
    for k, a in enumerate(angles):
        enc[k] = float(rotate(float(a)))
        frames[k] = capture()
    if return_to is not None:
        rotate(float(return_to))
    return frames, enc


def register_at_inspection(turntable: Turntable, camera: Camera, *,
                           T_base_cam: np.ndarray | None = None, angles=DEFAULT_ANGLES,
                           rotate=None, capture=None, **kwargs) -> PlantRegistration:
    """What the station's ``registering`` state calls: capture the views, register the plant.
    The plate is left at the first angle (0 by default)."""
    frames, enc = capture_registration_views(turntable, camera, angles, rotate=rotate,
                                             capture=capture, return_to=float(angles[0]))
    return register_plant(frames, enc, T_base_cam=T_base_cam, **kwargs)
