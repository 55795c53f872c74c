"""Posed capture datasets in nerfstudio's layout: ``transforms.json``, ``images/``, ``masks/``.

In memory a :class:`CaptureDataset` holds :class:`CaptureFrame` s whose pose ``T_plant_cam``
is camera-to-plant in the **OpenCV** convention (x right, y down, z forward), metres, plant
frame.  On disk ``transform_matrix`` is nerfstudio's camera-to-world in the **OpenGL**
convention (x right, y up, z back).  The two meet only in :func:`opencv_to_nerfstudio` /
:func:`nerfstudio_to_opencv`.

Importers: :func:`import_nerfstudio` (an existing nerfstudio dataset, global or per-frame
intrinsics) and :func:`import_colmap_text` (``cameras.txt`` + ``images.txt``).
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import jsonschema
import numpy as np

from drivers.interfaces import CameraIntrinsics

# nerfstudio camera-to-world is OpenGL-style: flip the camera's y and z axes.
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
RIGID_TOL = 1e-5
INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DIST_KEYS = ("k1", "k2", "p1", "p2", "k3")  # CameraIntrinsics.dist order


class DatasetError(ValueError):
    """A capture dataset is malformed; the message names the frame and the problem."""

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("; ".join(self.problems))


_NUM = {"type": "number"}
_MATRIX = {
    "type": "array",
    "minItems": 4,
    "maxItems": 4,
    "items": {"type": "array", "minItems": 4, "maxItems": 4, "items": _NUM},
}
_INTR_PROPS = {
    "camera_model": {"enum": ["OPENCV", "PINHOLE"]},
    "fl_x": {"type": "number", "exclusiveMinimum": 0},
    "fl_y": {"type": "number", "exclusiveMinimum": 0},
    "cx": _NUM,
    "cy": _NUM,
    "w": {"type": "integer", "minimum": 1},
    "h": {"type": "integer", "minimum": 1},
    **{k: _NUM for k in DIST_KEYS},
}

#: JSON Schema of the transforms.json this module writes (and reads; intrinsics may sit on the
#: top level, as nerfstudio's own datasets have them, or per frame, as ours do).
TRANSFORMS_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "Botany-Bot capture dataset (nerfstudio transforms.json)",
    "type": "object",
    "required": ["frames"],
    "properties": {
        **_INTR_PROPS,
        "frames": {
            "type": "array",
            "minItems": 1,
            "items": {
                "type": "object",
                "required": ["file_path", "transform_matrix"],
                "properties": {
                    **_INTR_PROPS,
                    "file_path": {"type": "string", "minLength": 1},
                    "mask_path": {"type": "string", "minLength": 1},
                    "transform_matrix": _MATRIX,
                    "eye": {"type": "string"},
                    "stop": {"type": "integer"},
                    "turntable_angle": _NUM,
                    "timestamp": _NUM,
                },
            },
        },
        "botanybot": {"type": "object"},
    },
}


# ---- in-memory types ----------------------------------------------------------------------


@dataclass
class CaptureFrame:
    image: np.ndarray  # H×W×3 uint8 RGB
    intrinsics: CameraIntrinsics
    T_plant_cam: np.ndarray  # 4×4 camera-to-plant, OpenCV convention, metres
    mask: np.ndarray | None = None  # H×W bool (plant, soil, pot), or None
    name: str = ""  # file stem; "" → frame_00000 …
    eye: str | None = None
    stop: int | None = None
    turntable_angle: float | None = None
    timestamp: float | None = None


@dataclass
class CaptureDataset:
    frames: list[CaptureFrame]
    meta: dict = field(default_factory=dict)  # the "botanybot" block: plant, frame, source …

    def __len__(self) -> int:
        return len(self.frames)


# ---- the one place the conventions meet ---------------------------------------------------


def opencv_to_nerfstudio(T_plant_cam: np.ndarray) -> np.ndarray:
    """OpenCV camera-to-plant → nerfstudio (OpenGL) ``transform_matrix``."""
    return np.asarray(T_plant_cam, np.float64) @ OPENCV_TO_OPENGL


def nerfstudio_to_opencv(transform_matrix: np.ndarray) -> np.ndarray:
    """nerfstudio (OpenGL) ``transform_matrix`` → OpenCV camera-to-plant."""
    return np.asarray(transform_matrix, np.float64) @ OPENCV_TO_OPENGL


def rigidity_problem(T: np.ndarray, tol: float = RIGID_TOL) -> str | None:
    """Why ``T`` is not a 4×4 rigid transform, or None."""
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4):
        return f"matrix has shape {T.shape}, not 4×4"
    if not np.all(np.isfinite(T)):
        return "matrix has non-finite entries"
    if not np.allclose(T[3], [0, 0, 0, 1], atol=tol):
        return f"bottom row is {T[3].tolist()}, not [0, 0, 0, 1]"
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol:
        return f"rotation is not orthonormal (|RᵀR − I| = {err:.2e})"
    if np.linalg.det(R) < 0:
        return "rotation is a reflection (det < 0)"
    return None


def _intrinsics_dict(K: CameraIntrinsics) -> dict:
    d = {"w": int(K.width), "h": int(K.height), "fl_x": float(K.fx), "fl_y": float(K.fy),
         "cx": float(K.cx), "cy": float(K.cy)}
    d.update({k: float(v) for k, v in zip(DIST_KEYS, K.dist, strict=True)})
    return d


def _intrinsics_from(entry: dict, top: dict) -> CameraIntrinsics:
    def get(k, default=None):
        return entry.get(k, top.get(k, default))

    return CameraIntrinsics(
        width=int(get("w")), height=int(get("h")), fx=float(get("fl_x")),
        fy=float(get("fl_y", get("fl_x"))), cx=float(get("cx")), cy=float(get("cy")),
        dist=tuple(float(get(k, 0.0)) for k in DIST_KEYS),
    )


def _frame_name(i: int, f: CaptureFrame) -> str:
    stem = f.name or f"frame_{i:05d}"
    bad = set('/\\:*?"<>| ')
    return "".join("_" if c in bad else c for c in stem)


# ---- write / read -------------------------------------------------------------------------


def to_transforms(ds: CaptureDataset) -> dict:
    """The transforms.json document for ``ds`` (file names from the frames' names)."""
    frames, seen = [], set()
    for i, f in enumerate(ds.frames):
        stem = _frame_name(i, f)
        if stem in seen:
            raise DatasetError(f"frame {i}: duplicate name {stem!r}")
        seen.add(stem)
        problem = rigidity_problem(f.T_plant_cam)
        if problem:
            raise DatasetError(f"frame {i} ({stem}): T_plant_cam: {problem}")
        entry = {"file_path": f"images/{stem}.png"}
        if f.mask is not None:
            entry["mask_path"] = f"masks/{stem}.png"
        entry["transform_matrix"] = opencv_to_nerfstudio(f.T_plant_cam).tolist()
        entry["camera_model"] = "OPENCV"
        entry.update(_intrinsics_dict(f.intrinsics))
        for k in ("eye", "stop", "turntable_angle", "timestamp"):
            v = getattr(f, k)
            if v is not None:
                entry[k] = v
        frames.append(entry)
    doc = {"camera_model": "OPENCV", "frames": frames}
    if ds.meta:
        doc["botanybot"] = copy.deepcopy(ds.meta)
    return doc


def write_dataset(ds: CaptureDataset, out: str | Path) -> Path:
    """Write ``ds`` under ``out``; refuses (and writes nothing) if any target file exists."""
    out = Path(out)
    if not ds.frames:
        raise DatasetError("a dataset needs at least one frame")
    doc = to_transforms(ds)
    for i, (f, e) in enumerate(zip(ds.frames, doc["frames"], strict=True)):
        K = f.intrinsics
        if f.image.shape[:2] != (K.height, K.width) or f.image.ndim != 3:
            raise DatasetError(
                f"frame {i} ({e['file_path']}): image is {f.image.shape}, intrinsics say "
                f"{K.width}×{K.height}"
            )
        if f.mask is not None and f.mask.shape != f.image.shape[:2]:
            raise DatasetError(f"frame {i}: mask is {f.mask.shape}, image {f.image.shape[:2]}")
    targets = [out / "transforms.json"]
    for e in doc["frames"]:
        targets.append(out / e["file_path"])
        if "mask_path" in e:
            targets.append(out / e["mask_path"])
    existing = [str(t) for t in targets if t.exists()]
    if existing:
        raise FileExistsError(
            f"refusing to overwrite {len(existing)} existing capture file(s) in {out}, e.g. "
            f"{existing[0]}; write to a new folder"
        )
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(parents=True, exist_ok=True)
    for f, e in zip(ds.frames, doc["frames"], strict=True):
        _imwrite(out / e["file_path"], cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
        if f.mask is not None:
            _imwrite(out / e["mask_path"], np.asarray(f.mask, bool).astype(np.uint8) * 255)
    tmp = out / "transforms.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.replace(out / "transforms.json")
    return out / "transforms.json"


def _imwrite(path: Path, img: np.ndarray) -> None:
    if not cv2.imwrite(str(path), img):
        raise DatasetError(f"could not write {path}")


def _load_doc(root: Path) -> dict:
    path = root / "transforms.json"
    if not path.is_file():
        raise DatasetError(f"{path}: missing transforms.json")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e


def _schema_problems(doc: dict) -> list[str]:
    v = jsonschema.Draft202012Validator(TRANSFORMS_SCHEMA)
    out = []
    for err in sorted(v.iter_errors(doc), key=lambda e: list(e.path)):
        where = "/".join(str(p) for p in err.path) or "(top level)"
        if len(err.path) >= 2 and err.path[0] == "frames":
            rest = "/".join(str(p) for p in list(err.path)[2:])
            where = f"frame {err.path[1]}" + (f" field {rest}" if rest else "")
        out.append(f"{where}: {err.message}")
    return out


def _frame_problems(root: Path, i: int, e: dict, top: dict, read: bool) -> list[str]:
    name = f"frame {i} ({e.get('file_path', '?')})"
    probs = []
    missing = [k for k in INTRINSIC_KEYS if k not in e and k not in top and k != "fl_y"]
    if missing:
        probs.append(f"{name}: missing field(s) {', '.join(missing)} (per frame or top level)")
    problem = rigidity_problem(np.asarray(e.get("transform_matrix", np.eye(4)), np.float64))
    if problem:
        probs.append(f"{name}: transform_matrix is not rigid: {problem}")
    wh = None
    if not missing:
        wh = (int(e.get("w", top.get("w", 0))), int(e.get("h", top.get("h", 0))))
    shape = _file_problems(probs, name, "image", root / e["file_path"], cv2.IMREAD_COLOR,
                           read, wh, "w×h say")
    if "mask_path" in e:
        _file_problems(probs, name, "mask", root / e["mask_path"], cv2.IMREAD_UNCHANGED,
                       read, shape, "image")
    return probs


def _file_problems(probs: list[str], name: str, kind: str, path: Path, flags: int, read: bool,
                   want_wh: tuple[int, int] | None, against: str) -> tuple[int, int] | None:
    """Check one image or mask file: exists, (with ``read``) decodes, is ``want_wh`` (w, h).

    Appends what is wrong to ``probs``; returns the decoded (w, h), or None.
    """
    if not path.is_file():
        probs.append(f"{name}: missing {kind} {path}")
        return None
    if not read:
        return None
    img = cv2.imread(str(path), flags)
    if img is None:
        probs.append(f"{name}: unreadable or corrupt {kind} {path}")
        return None
    wh = (img.shape[1], img.shape[0])
    if want_wh is not None and wh != tuple(want_wh):
        probs.append(f"{name}: {kind} is {wh[0]}×{wh[1]} but {against} "
                     f"{want_wh[0]}×{want_wh[1]}")
    return wh


def validate_dataset(root: str | Path, *, raise_on_error: bool = False,
                     read_files: bool = True) -> list[str]:
    """Problems with the dataset under ``root`` (empty list: fine).

    Checks the schema, each frame's fields, rigidity of ``transform_matrix``, that image and
    mask exist, decode, and match ``w``/``h`` (``read_files=False`` skips decoding).
    ``raise_on_error`` raises :class:`DatasetError` instead of returning problems.
    """
    root = Path(root)
    try:
        doc = _load_doc(root)
    except DatasetError as e:
        if raise_on_error:
            raise
        return e.problems
    probs = _schema_problems(doc)
    frames = doc.get("frames") if isinstance(doc, dict) else None
    if isinstance(frames, list):
        top = {k: v for k, v in doc.items() if k != "frames"}
        for i, e in enumerate(frames):
            if isinstance(e, dict) and isinstance(e.get("file_path"), str):
                probs += _frame_problems(root, i, e, top, read_files)
    if probs and raise_on_error:
        raise DatasetError(probs)
    return probs


def read_dataset(root: str | Path, *, validate: bool = True) -> CaptureDataset:
    """Load a dataset (ours or any nerfstudio one with OPENCV/PINHOLE cameras)."""
    root = Path(root)
    if validate:
        validate_dataset(root, raise_on_error=True, read_files=False)
    doc = _load_doc(root)
    top = {k: v for k, v in doc.items() if k != "frames"}
    frames = []
    for i, e in enumerate(doc["frames"]):
        img = cv2.imread(str(root / e["file_path"]), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"frame {i} ({e['file_path']}): unreadable image")
        K = _intrinsics_from(e, top)
        if img.shape[:2] != (K.height, K.width):
            raise DatasetError(
                f"frame {i} ({e['file_path']}): image is {img.shape[1]}×{img.shape[0]} but w×h "
                f"say {K.width}×{K.height}"
            )
        mask = None
        if "mask_path" in e:
            m = cv2.imread(str(root / e["mask_path"]), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise DatasetError(f"frame {i} ({e['mask_path']}): unreadable or corrupt mask")
            if m.shape != img.shape[:2]:
                raise DatasetError(f"frame {i} ({e['mask_path']}): mask size {m.shape[::-1]} "
                                   f"≠ image {img.shape[1::-1]}")
            mask = m > 127
        frames.append(CaptureFrame(
            image=cv2.cvtColor(img, cv2.COLOR_BGR2RGB),
            intrinsics=K,
            T_plant_cam=nerfstudio_to_opencv(e["transform_matrix"]),
            mask=mask,
            name=Path(e["file_path"]).stem,
            eye=e.get("eye"),
            stop=e.get("stop"),
            turntable_angle=e.get("turntable_angle"),
            timestamp=e.get("timestamp"),
        ))
    return CaptureDataset(frames, meta=copy.deepcopy(doc.get("botanybot", {})))


# ---- importers ----------------------------------------------------------------------------


def import_nerfstudio(src: str | Path, out: str | Path | None = None) -> CaptureDataset:
    """An existing nerfstudio dataset (top-level or per-frame intrinsics) → ours.

    With ``out`` the converted dataset is also written there (images re-encoded as PNG,
    per-frame intrinsics, our schema).
    """
    ds = read_dataset(src)
    ds.meta.setdefault("source", f"imported from nerfstudio dataset {Path(src)}")
    if out is not None:
        write_dataset(ds, out)
    return ds


COLMAP_MODELS = {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"}


def _colmap_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise DatasetError(f"{path}: missing COLMAP file")
    return [ln.strip() for ln in path.read_text().splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]


def read_colmap_cameras(path: str | Path) -> dict[int, CameraIntrinsics]:
    """``cameras.txt`` → camera id → intrinsics."""
    cams = {}
    for ln in _colmap_lines(Path(path)):
        tok = ln.split()
        cid, model, w, h = int(tok[0]), tok[1], int(tok[2]), int(tok[3])
        p = [float(x) for x in tok[4:]]
        dist = [0.0] * 5  # k1 k2 p1 p2 k3
        if model not in COLMAP_MODELS:
            raise DatasetError(
                f"{path}: camera {cid}: unsupported COLMAP model {model} "
                f"(supported: {', '.join(sorted(COLMAP_MODELS))})"
            )
        try:
            if model == "SIMPLE_PINHOLE":
                f, cx, cy = p
                fx = fy = f
            elif model == "PINHOLE":
                fx, fy, cx, cy = p
            elif model == "SIMPLE_RADIAL":
                f, cx, cy, dist[0] = p
                fx = fy = f
            elif model == "RADIAL":
                f, cx, cy, dist[0], dist[1] = p
                fx = fy = f
            else:  # OPENCV
                fx, fy, cx, cy, dist[0], dist[1], dist[2], dist[3] = p
        except ValueError as e:
            raise DatasetError(f"{path}: camera {cid}: {model} expects other parameters "
                               f"than {p}") from e
        cams[cid] = CameraIntrinsics(w, h, fx, fy, cx, cy, tuple(dist))
    return cams


def quat_to_rot(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if n < 1e-12:
        raise DatasetError("zero quaternion")
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def read_colmap_images(path: str | Path) -> list[tuple[str, int, np.ndarray]]:
    """``images.txt`` → (image name, camera id, T_world_cam OpenCV) in file order.

    Each image takes two lines (the pose line, then 2D points, which may be empty);
    comments are skipped, so the points line is found by position among raw lines.
    """
    raw = [ln for ln in Path(path).read_text().splitlines() if not ln.startswith("#")] \
        if Path(path).is_file() else None
    if raw is None:
        raise DatasetError(f"{path}: missing COLMAP file")
    out = []
    i = 0
    while i < len(raw):
        ln = raw[i].strip()
        if not ln:
            i += 1
            continue
        tok = ln.split()
        if len(tok) < 10:
            raise DatasetError(f"{path}: bad image line {ln!r}")
        qw, qx, qy, qz, tx, ty, tz = (float(x) for x in tok[1:8])
        cam_id, name = int(tok[8]), " ".join(tok[9:])
        T_cam_world = np.eye(4)
        T_cam_world[:3, :3] = quat_to_rot(qw, qx, qy, qz)
        T_cam_world[:3, 3] = (tx, ty, tz)
        R, t = T_cam_world[:3, :3], T_cam_world[:3, 3]
        T_world_cam = np.eye(4)
        T_world_cam[:3, :3] = R.T
        T_world_cam[:3, 3] = -R.T @ t
        out.append((name, cam_id, T_world_cam))
        i += 2  # skip the POINTS2D line
    return out


def import_colmap_text(
    model_dir: str | Path,
    images_dir: str | Path,
    *,
    masks_dir: str | Path | None = None,
    T_plant_world: np.ndarray | None = None,
    scale: float = 1.0,
) -> CaptureDataset:
    """A COLMAP text model (``cameras.txt``, ``images.txt``) + its images → a dataset.

    COLMAP's world is arbitrary: ``scale`` (metres per COLMAP unit) and ``T_plant_world``
    (applied after scaling) put it in the plant frame.  ``masks_dir`` may hold masks named like
    the images (PNG).
    """
    model_dir, images_dir = Path(model_dir), Path(images_dir)
    cams = read_colmap_cameras(model_dir / "cameras.txt")
    T_pw = np.eye(4) if T_plant_world is None else np.asarray(T_plant_world, np.float64)
    frames = []
    for name, cid, T_wc in read_colmap_images(model_dir / "images.txt"):
        if cid not in cams:
            raise DatasetError(f"image {name}: camera {cid} is not in cameras.txt")
        img = cv2.imread(str(images_dir / name), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"image {name}: missing or unreadable in {images_dir}")
        K = cams[cid]
        if img.shape[:2] != (K.height, K.width):
            raise DatasetError(f"image {name}: is {img.shape[1]}×{img.shape[0]}, camera {cid} "
                               f"says {K.width}×{K.height}")
        T = T_wc.copy()
        T[:3, 3] *= scale
        mask = None
        if masks_dir is not None:
            mp = Path(masks_dir) / (Path(name).stem + ".png")
            m = cv2.imread(str(mp), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise DatasetError(f"image {name}: missing or unreadable mask {mp}")
            mask = m > 127
        frames.append(CaptureFrame(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), K, T_pw @ T,
                                   mask=mask, name=Path(name).stem))
    if not frames:
        raise DatasetError(f"{model_dir / 'images.txt'}: no images")
    return CaptureDataset(frames, meta={"source": f"imported from COLMAP model {model_dir}"})


def dataset_from_scan(scan_dir, calibration_dir, out_dir, **kwargs):
    """A plant-on scan → its capture dataset; see
    :func:`reconstruction.capture.dataset_from_scan` (calibration and masking live there)."""
    from reconstruction.capture import dataset_from_scan as run

    return run(scan_dir, calibration_dir, out_dir, **kwargs)
