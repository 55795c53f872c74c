"""Capture dataset → training views: undistorted, downscaled, as torch tensors.

The rasterizer is a pinhole one, so images and masks are undistorted once here (same K).
Downscaling by an integer factor averages pixel blocks: the mask becomes a coverage in
[0, 1] (the target of the alpha loss) and ``inside`` marks pixels wholly covered by the plant,
where colour is compared (a mixed edge pixel's colour depends on the lightbox behind it).

ArUco markers (the turntable's and the tag stuck on the pot) are cut out of the masks by
design (``reconstruction.masking``), but the tag hides pot, not free space: pixels inside
detected markers are marked ``unknown`` — no alpha supervision there, no carving of the hull,
and left out of the alpha IoU.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from reconstruction.dataset import CaptureFrame, read_dataset


@dataclass
class View:
    name: str
    image: torch.Tensor  # [H, W, 3] float32 RGB in [0, 1]
    coverage: torch.Tensor  # [H, W] float32 plant coverage in [0, 1]
    inside: torch.Tensor  # [H, W] bool: pixel wholly covered by the plant
    unknown: torch.Tensor  # [H, W] bool: inside a detected ArUco marker and not plant
    viewmat: torch.Tensor  # [4, 4] T_cam_plant (OpenCV), float32
    K: torch.Tensor  # [3, 3] pinhole intrinsics at this resolution, pixel centres at integers
    width: int
    height: int

    @property
    def centre(self) -> np.ndarray:
        """Camera centre in the plant frame."""
        V = self.viewmat.double().numpy()
        return -V[:3, :3].T @ V[:3, 3]


def frame_to_view(f: CaptureFrame, downscale: int = 1) -> View:
    """One frame → a pinhole view at 1/``downscale`` resolution."""
    return frame_to_views(f, (downscale,))[0]


def frame_to_views(f: CaptureFrame, downscales=(1,)) -> list[View]:
    """One frame → pinhole views at each 1/``downscale`` (one undistortion, one marker search)."""
    if f.mask is None:
        raise ValueError(f"frame {f.name}: no mask; reconstruction needs the plant masks "
                         "(mask_path in transforms.json)")
    for s in downscales:
        if s < 1 or int(s) != s:
            raise ValueError(f"downscale must be a positive integer, got {s}")
    K0 = f.intrinsics
    img0 = f.image.astype(np.float32) / 255.0
    mask0 = f.mask.astype(np.float32)
    markers0 = (_markers(f.image) & ~f.mask).astype(np.float32)
    if any(abs(d) > 0 for d in K0.dist):
        mx, my = cv2.initUndistortRectifyMap(K0.K, np.asarray(K0.dist), None, K0.K,
                                             (K0.width, K0.height), cv2.CV_32FC1)
        img0 = cv2.remap(img0, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask0 = cv2.remap(mask0, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        markers0 = cv2.remap(markers0, mx, my, cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT)
    T_cam_plant = torch.tensor(np.linalg.inv(f.T_plant_cam), dtype=torch.float32)
    out = []
    for s in (int(d) for d in downscales):
        h, w = K0.height // s, K0.width // s
        img, mask, markers = img0, mask0, markers0
        if s > 1:
            img = img[: h * s, : w * s].reshape(h, s, w, s, 3).mean((1, 3))
            mask = mask[: h * s, : w * s].reshape(h, s, w, s).mean((1, 3))
            markers = markers[: h * s, : w * s].reshape(h, s, w, s).max((1, 3))
        K = np.array([[K0.fx / s, 0, (K0.cx + 0.5) / s - 0.5],
                      [0, K0.fy / s, (K0.cy + 0.5) / s - 0.5], [0, 0, 1]])
        out.append(View(f.name, torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)),
                        torch.from_numpy(np.ascontiguousarray(mask, dtype=np.float32)),
                        torch.from_numpy(mask > 0.999), torch.from_numpy(markers > 0),
                        T_cam_plant.clone(), torch.tensor(K, dtype=torch.float32), w, h))
    return out


_DETECTOR = None
QUIET_ZONE_MODULES = 1  # a printed marker's white margin, in modules of its grid


def _markers(image_rgb: np.ndarray, margin_px: int = 2) -> np.ndarray:
    """Pixels of the detected ArUco prints: the black-bordered square grown by its white quiet
    zone (the detector finds only the black border, but the mask cuts out the whole print),
    plus ``margin_px``."""
    global _DETECTOR
    from reconstruction.masking import LightboxParams

    name = LightboxParams().marker_dictionary
    if _DETECTOR is None:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        _DETECTOR = (cv2.aruco.ArucoDetector(d, cv2.aruco.DetectorParameters()),
                     d.markerSize + 2)  # data bits + the black border, in modules
    det, modules = _DETECTOR
    corners, _, _ = det.detectMarkers(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY))
    out = np.zeros(image_rgb.shape[:2], np.uint8)
    grow = (modules + 2 * QUIET_ZONE_MODULES) / modules
    for c in corners:
        q = c.reshape(4, 2).astype(np.float64)
        centre = q.mean(0)
        cv2.fillConvexPoly(out, np.round(centre + grow * (q - centre)).astype(np.int32), 1)
    if margin_px > 0:
        out = cv2.dilate(out, np.ones((2 * margin_px + 1, 2 * margin_px + 1), np.uint8))
    return out.astype(bool)


def load_views(capture_dir: str | Path, downscale: int = 1) -> list[View]:
    return load_view_pyramid(capture_dir, (downscale,))[downscale]


def load_view_pyramid(capture_dir: str | Path, downscales) -> dict[int, list[View]]:
    """{downscale: views}: every frame read, undistorted and searched for markers once."""
    ds = read_dataset(capture_dir)
    levels = sorted({int(s) for s in downscales})
    out: dict[int, list[View]] = {s: [] for s in levels}
    for f in ds.frames:
        for s, v in zip(levels, frame_to_views(f, levels), strict=True):
            out[s].append(v)
    return out


def split_views(views: list, every: int = 8) -> tuple[list, list]:
    """(train, held-out): every ``every``-th view (0, 8, 16, …) is held out."""
    if every < 2:
        raise ValueError(f"hold-out period must be ≥ 2, got {every}")
    return ([v for i, v in enumerate(views) if i % every],
            [v for i, v in enumerate(views) if i % every == 0])
