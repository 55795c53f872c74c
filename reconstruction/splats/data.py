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
    if f.mask is None:
        raise ValueError(f"frame {f.name}: no mask; reconstruction needs the plant masks "
                         "(mask_path in transforms.json)")
    if downscale < 1 or int(downscale) != downscale:
        raise ValueError(f"downscale must be a positive integer, got {downscale}")
    K0 = f.intrinsics
    img = f.image.astype(np.float32) / 255.0
    mask = f.mask.astype(np.float32)
    markers = (_markers(f.image) & ~f.mask).astype(np.float32)
    if any(abs(d) > 0 for d in K0.dist):
        mx, my = cv2.initUndistortRectifyMap(K0.K, np.asarray(K0.dist), None, K0.K,
                                             (K0.width, K0.height), cv2.CV_32FC1)
        img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mask = cv2.remap(mask, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        markers = cv2.remap(markers, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    s = int(downscale)
    h, w = K0.height // s, K0.width // s
    if s > 1:
        img = img[: h * s, : w * s].reshape(h, s, w, s, 3).mean((1, 3))
        mask = mask[: h * s, : w * s].reshape(h, s, w, s).mean((1, 3))
        markers = markers[: h * s, : w * s].reshape(h, s, w, s).max((1, 3))
    K = np.array([[K0.fx / s, 0, (K0.cx + 0.5) / s - 0.5],
                  [0, K0.fy / s, (K0.cy + 0.5) / s - 0.5], [0, 0, 1]])
    T_cam_plant = np.linalg.inv(f.T_plant_cam)
    return View(f.name, torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(mask, dtype=np.float32)),
                torch.from_numpy(mask > 0.999), torch.from_numpy(markers > 0),
                torch.tensor(T_cam_plant, dtype=torch.float32),
                torch.tensor(K, dtype=torch.float32), w, h)


_DETECTOR = None


def _markers(image_rgb: np.ndarray) -> np.ndarray:
    """Pixels inside detected ArUco markers (2-px margin), via the masking module's detector."""
    global _DETECTOR
    if _DETECTOR is None:
        from reconstruction.masking import LightboxMasker, LightboxParams

        _DETECTOR = LightboxMasker(params=LightboxParams(marker_dilate_px=2))
    return _DETECTOR.marker_mask(image_rgb)


def load_views(capture_dir: str | Path, downscale: int = 1) -> list[View]:
    ds = read_dataset(capture_dir)
    return [frame_to_view(f, downscale) for f in ds.frames]


def split_views(views: list, every: int = 8) -> tuple[list, list]:
    """(train, held-out): every ``every``-th view (0, 8, 16, …) is held out."""
    if every < 2:
        raise ValueError(f"hold-out period must be ≥ 2, got {every}")
    return ([v for i, v in enumerate(views) if i % every],
            [v for i, v in enumerate(views) if i % every == 0])
