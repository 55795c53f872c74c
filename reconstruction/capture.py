"""From a scan directory to a calibration and a posed, masked capture dataset.

The steps the run (and ``botanybot calibrate``) chains after ``station.scan``:

* :func:`calibrate_scan_dir` — the ring calibration (and, when the pot tags show, the plant
  frame) of the views in a scan directory → ``calibration.json``.
* :func:`dataset_from_scan` — a plant-on scan → its own calibration (so each stop's landing
  error is fitted from that pass), masks, and the nerfstudio dataset in the plant frame; an
  earlier calibration pass, if given, is checked against it (a knocked camera is an error).
* :func:`build_capture` — both into one folder, for a single plant-on scan.

The camera model (each eye's intrinsics and each stereo camera's factory extrinsics) comes
from the devices (:func:`camera_model_from_devices`) and is kept beside the scan as
``cameras.json``.  Nothing already written is overwritten: outputs are assembled in a
``.partial`` sibling and renamed into place when complete; a finished output is adopted.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from drivers.atomic_files import fsync_write
from drivers.interfaces import CameraIntrinsics, Frame
from reconstruction.calibration import (
    CalibrationError,
    ScanCalibration,
    calibrate_scan,
    estimate_plant_frame,
    pose_error,
)
from reconstruction.dataset import CaptureDataset, CaptureFrame, validate_dataset, write_dataset
from reconstruction.marker_layout import POT_TAGS, PotTags
from reconstruction.masking import LightboxMasker, MaskContext, Masker, Sam2Masker
from reconstruction.scan_index import load_view_image, read_index

CAMERAS_FILE = "cameras.json"
CALIBRATION_FILE = "calibration.json"
MAX_DRIFT_MM, MAX_DRIFT_DEG = 3.0, 0.3  # eye pose change between two passes that is an error


# ---- the camera model -----------------------------------------------------------------------


@dataclass
class CameraModel:
    """What the devices say about their optics: per-eye lens, per-pair stereo extrinsics."""

    intrinsics: dict[str, CameraIntrinsics]
    stereo_pairs: list[tuple[str, str, np.ndarray]]  # (left eye, right eye, T_left_right)

    def to_json(self) -> dict:
        return {
            "eyes": {e: asdict(K) for e, K in sorted(self.intrinsics.items())},
            "stereo_pairs": [{"left": a, "right": b, "T_left_right": np.asarray(T).tolist()}
                             for a, b, T in self.stereo_pairs],
        }

    @classmethod
    def from_json(cls, doc: dict, where: str = CAMERAS_FILE) -> CameraModel:
        try:
            intr = {e: CameraIntrinsics(**{**d, "dist": tuple(d["dist"])})
                    for e, d in doc["eyes"].items()}
            pairs = [(p["left"], p["right"], np.asarray(p["T_left_right"], np.float64))
                     for p in doc.get("stereo_pairs", [])]
        except (KeyError, TypeError, ValueError) as e:
            raise CalibrationError(f"{where}: not a camera model ({e})") from e
        return cls(intr, pairs)


def camera_model_from_devices(stereo_cameras) -> CameraModel:
    """The camera model of ``StereoCamera`` devices (their intrinsics and factory extrinsics)."""
    intr, pairs = {}, []
    for cam in stereo_cameras:
        (left, right), (K_l, K_r) = cam.eyes, cam.intrinsics
        intr[left], intr[right] = K_l, K_r
        pairs.append((left, right, np.asarray(cam.T_left_right, np.float64)))
    return CameraModel(intr, pairs)


def write_camera_model(scan_dir: str | Path, model: CameraModel) -> Path:
    """Keep ``model`` beside a scan; an existing different one is refused, never replaced."""
    path = Path(scan_dir) / CAMERAS_FILE
    doc = model.to_json()
    if path.exists():
        if read_camera_model(scan_dir).to_json() != CameraModel.from_json(doc).to_json():
            raise FileExistsError(f"{path} already holds a different camera model; the scan "
                                  f"was taken with other cameras than these")
        return path
    fsync_write(path, json.dumps(doc, indent=1).encode())
    return path


def read_camera_model(scan_dir: str | Path) -> CameraModel:
    path = Path(scan_dir) / CAMERAS_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no camera model beside the scan; give the station (botanybot calibrate "
            f"--station FILE) or pass cameras=camera_model_from_devices(stereo_cameras)")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON ({e})") from e
    return CameraModel.from_json(doc, str(path))


# ---- scan directories -----------------------------------------------------------------------


def load_scan(scan_dir: str | Path, cameras: CameraModel):
    """(frames_by_stop, angles, views): every captured view as a Frame, the encoder angles."""
    scan_dir = Path(scan_dir)
    views = read_index(scan_dir)
    if not views:
        raise FileNotFoundError(f"{scan_dir}: no captured views (no frames.jsonl entries)")
    frames, angles = {}, {}
    for v in views:
        if v.eye not in cameras.intrinsics:
            raise CalibrationError(f"{scan_dir}: view {v.file} is from eye {v.eye!r}, which the "
                                   f"camera model lacks (has {sorted(cameras.intrinsics)})")
        K = cameras.intrinsics[v.eye]
        if (v.width, v.height) != (K.width, K.height):
            raise CalibrationError(f"{scan_dir}: view {v.file} is {v.width}×{v.height}, eye "
                                   f"{v.eye} is {K.width}×{K.height}")
        img = load_view_image(scan_dir, v)
        if angles.setdefault(v.stop, v.angle_encoder) != v.angle_encoder:
            raise CalibrationError(f"{scan_dir}: stop {v.stop} has two encoder angles")
        frames.setdefault(v.stop, []).append(Frame(img, v.timestamp, v.eye, K, v.exposure_s))
    return frames, angles, views


def _pairs_present(cameras: CameraModel, frames) -> list:
    eyes = {f.camera for fs in frames.values() for f in fs}
    return [p for p in cameras.stereo_pairs if p[0] in eyes and p[1] in eyes]


def calibrate_views(scan_dir: str | Path, cameras: CameraModel, *, min_views_per_eye: int = 3,
                    tags: PotTags = POT_TAGS, tag_distance: float | None = None,
                    tag_height: float | None = None, need_plant: bool = False):
    """(calibration, frames_by_stop, views) of a scan directory's views: the ring calibration,
    and the plant frame too when the pot tags show (``need_plant``: or an error)."""
    frames, angles, views = load_scan(scan_dir, cameras)
    calib = calibrate_scan(frames, angles, cameras.intrinsics,
                           stereo_pairs=_pairs_present(cameras, frames))
    partner = {**calib.stereo_pairs, **{p: r for r, p in calib.stereo_pairs.items()}}
    for e in calib.eyes:  # every eye (or its stereo partner) must see the ring often enough
        group = [e] + ([partner[e]] if e in partner else [])
        n = sum(any(calib.detected(g, k) for g in group) for k in calib.stops)
        if n < min_views_per_eye:
            who = f"eye {e!r}" + (f" (or its stereo partner {partner[e]!r})" if e in partner
                                  else "")
            raise CalibrationError(f"{scan_dir}: {who} shows a ring marker in {n} of "
                                   f"{len(calib.stops)} views; at least {min_views_per_eye} "
                                   f"are needed")
    try:
        estimate_plant_frame(calib, tags=tags, tag_distance=tag_distance, tag_height=tag_height)
    except CalibrationError as e:
        if need_plant:
            raise CalibrationError(f"{scan_dir}: no plant frame: {e}") from e
        calib.notes.append(f"no plant frame: {e}")
    return calib, frames, views


def calibration_to_json(calib: ScanCalibration, source: str) -> dict:
    """Per eye: pose at plate angle 0 and the axis in its frame; per view: T_turntable_cam at
    that stop, whether its own markers entered the fit (else derived), its residual."""
    eyes = {}
    for e in calib.eyes:
        T0 = calib.T_cam_turntable0[e]
        eyes[e] = {
            "T_cam_turntable0": T0.tolist(),
            "axis_direction_cam": T0[:3, 2].tolist(),  # the plate's rotation axis, eye frame
            "axis_point_cam": T0[:3, 3].tolist(),  # the plate's top centre, eye frame
            "rms_px": _num(calib.rms_px[e]),
            "tied_to": calib.stereo_pairs.get(e),
        }
    views = []
    for (e, k), o in sorted(calib.observations.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        views.append({
            "eye": e, "stop": k, "angle": calib.angles[k],
            "T_turntable_cam": calib.T_turntable_cam_at_stop(e, k).tolist(),
            "derived": calib.derived(e, k), "ring_markers": o.ring_ids,
            "rms_px": _num(calib.rms_px_view[(e, k)]),
        })
    doc = {
        "source": source,
        "eyes": eyes,
        "stop_correction_rad": {str(k): v for k, v in calib.stop_correction.items()},
        "corner_bias_px": calib.corner_bias_px,
        "views": views,
        "summary": calib.summary(),
        "notes": calib.notes,
        "plant": calib.plant.summary() if calib.plant is not None else None,
    }
    return json.loads(json.dumps(doc, default=_np_default))


def _num(x: float):
    return None if not math.isfinite(x) else float(x)


def _np_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def calibrate_scan_dir(views_dir: str | Path, out_dir: str | Path, *,
                       cameras: CameraModel | None = None, min_views_per_eye: int = 3,
                       tags: PotTags = POT_TAGS) -> Path:
    """Calibrate the views in ``views_dir`` → ``out_dir/calibration.json`` (never replaced)."""
    out = Path(out_dir) / CALIBRATION_FILE
    if out.exists():
        raise FileExistsError(f"{out} exists; calibrate into a new folder")
    cameras = cameras or read_camera_model(views_dir)
    calib, _, _ = calibrate_views(views_dir, cameras, min_views_per_eye=min_views_per_eye,
                                  tags=tags)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    doc = calibration_to_json(calib, str(views_dir))
    doc["cameras"] = cameras.to_json()
    fsync_write(out, json.dumps(doc, indent=1).encode())
    return out


# ---- the dataset ----------------------------------------------------------------------------


def make_masker(masking: str, sam2_checkpoint: str | Path | None = None) -> Masker | None:
    """The recipe's masking method: "lightbox" (default), "sam2" (local weights) or "none"."""
    if masking == "lightbox":
        return LightboxMasker()
    if masking == "sam2":
        return Sam2Masker(sam2_checkpoint)
    if masking == "none":
        return None
    raise ValueError(f"masking must be 'lightbox', 'sam2' or 'none', got {masking!r}")


def capture_dataset(calib: ScanCalibration, frames_by_stop: dict, views, masker: Masker | None,
                    meta: dict) -> CaptureDataset:
    """Every view of the scan posed in the plant frame (derived poses included), masked."""
    by_key = {(f.camera, k): f for k, fs in frames_by_stop.items() for f in fs}
    out = []
    for v in sorted(views, key=lambda v: (v.stop, v.eye)):
        f = by_key[(v.eye, v.stop)]
        mask = None if masker is None else masker.mask(f.image, MaskContext(eye=v.eye,
                                                                            stop=v.stop))
        out.append(CaptureFrame(
            image=f.image, intrinsics=f.intrinsics, T_plant_cam=calib.T_plant_cam(v.eye, v.stop),
            mask=mask, name=f"{v.eye}_{v.stop:02d}", eye=v.eye, stop=v.stop,
            turntable_angle=float(calib.angles[v.stop]), timestamp=float(v.timestamp)))
    return CaptureDataset(out, meta=meta)


def eye_drift(calib: ScanCalibration, reference: dict) -> dict:
    """eye → (mm, deg) between this pass's pose and a calibration.json's, at plate angle 0."""
    out = {}
    for e in calib.eyes:
        if e in reference["eyes"]:
            T_ref = np.asarray(reference["eyes"][e]["T_cam_turntable0"], np.float64)
            p, a = pose_error(np.linalg.inv(calib.T_cam_turntable0[e]), np.linalg.inv(T_ref))
            out[e] = (1000 * p, a)
    return out


def dataset_from_scan(scan_dir: str | Path, calibration_dir: str | Path | None,
                      out_dir: str | Path, *, masking: str = "lightbox",
                      cameras: CameraModel | None = None, masker: Masker | None = None,
                      sam2_checkpoint: str | Path | None = None,
                      tag_distance: float | None = None, tag_height: float | None = None,
                      max_drift_mm: float = MAX_DRIFT_MM,
                      max_drift_deg: float = MAX_DRIFT_DEG) -> Path:
    """The capture dataset of a plant-on scan, written into ``out_dir`` (a new folder).

    The scan calibrates itself (its own stops' landing errors, its own pot-tag plant frame);
    ``calibration_dir`` (an earlier pass's ``calibration.json``), when given, must agree with it
    to within ``max_drift_mm``/``max_drift_deg`` per eye, else the cameras moved between the
    passes and the scan is refused.  Writes ``calibration.json`` (this scan's) beside
    ``transforms.json``, ``images/`` and ``masks/``.  An ``out_dir`` holding a valid dataset
    is adopted (returned as is); any other non-empty ``out_dir`` is refused.
    """
    out = Path(out_dir)
    if _adopt(out):
        return out / "transforms.json"
    ref_path = None if calibration_dir is None else Path(calibration_dir) / CALIBRATION_FILE
    if ref_path is not None and not ref_path.is_file():
        raise FileNotFoundError(f"{ref_path}: no calibration there")
    cameras = cameras or read_camera_model(scan_dir)
    masker = masker if masker is not None else make_masker(masking, sam2_checkpoint)
    calib, frames, views = calibrate_views(scan_dir, cameras, tag_distance=tag_distance,
                                           tag_height=tag_height, need_plant=True)
    drift = {}
    if ref_path is not None:
        drift = eye_drift(calib, json.loads(ref_path.read_text()))
        moved = {e: d for e, d in drift.items() if d[0] > max_drift_mm or d[1] > max_drift_deg}
        if moved:
            e, (mm, deg) = next(iter(moved.items()))
            raise CalibrationError(
                f"eye {e} moved {mm:.1f} mm / {deg:.2f}° between the calibration pass "
                f"({calibration_dir}) and the scan ({scan_dir}); recalibrate")
    calib_doc = calibration_to_json(calib, str(scan_dir))
    calib_doc["cameras"] = cameras.to_json()
    meta = {
        "frame": "plant: origin at the pot's bottom centre, z up, −y toward pot tag "
                 f"{POT_TAGS.first_id}; metres",
        "source": str(scan_dir),
        "calibration": "calibration.json",
        "views_total": calib.views_total,
        "views_derived": sum(calib.derived(e, k) for e, k in calib.observations),
        "views_paper_rule": calib.views_paper_rule,
        "masking": type(masker).__name__ if masker is not None else "none",
        "drift_vs_calibration_pass": {e: {"mm": round(d[0], 3), "deg": round(d[1], 4)}
                                      for e, d in drift.items()},
    }
    ds = capture_dataset(calib, frames, views, masker, meta)
    tmp = _fresh_partial(out)
    write_dataset(ds, tmp)
    fsync_write(tmp / CALIBRATION_FILE, json.dumps(calib_doc, indent=1).encode())
    problems = validate_dataset(tmp)
    if problems:  # what we wrote must read back clean
        raise CalibrationError(f"the written dataset does not validate: {problems[0]}")
    _place(tmp, out)
    return out / "transforms.json"


def build_capture(scan_dir: str | Path, out_dir: str | Path, **kwargs) -> Path:
    """One plant-on scan → calibration + dataset in ``out_dir`` (what ``botanybot calibrate``
    and a run without a separate calibration pass do)."""
    return dataset_from_scan(scan_dir, None, out_dir, **kwargs)


# ---- never overwrite ------------------------------------------------------------------------


def _adopt(out: Path) -> bool:
    """True if ``out`` already holds a finished dataset; error if it holds anything else."""
    if not out.exists():
        return False
    if not out.is_dir():
        raise FileExistsError(f"{out} exists and is not a folder")
    if not any(out.iterdir()):
        return False
    if (out / "transforms.json").is_file() and (out / CALIBRATION_FILE).is_file():
        problems = validate_dataset(out)
        if not problems:
            return True
        raise FileExistsError(f"{out} holds a dataset that does not validate ({problems[0]}); "
                              f"it is left as is: write to a new folder")
    raise FileExistsError(f"{out} is not empty and holds no finished dataset; refusing to "
                          f"write into it")


def _fresh_partial(out: Path) -> Path:
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)  # a build killed half way: computed, not captured; redo it
    return tmp


def _place(tmp: Path, out: Path) -> None:
    if out.exists():
        out.rmdir()  # empty (checked by _adopt)
    os.replace(tmp, out)
