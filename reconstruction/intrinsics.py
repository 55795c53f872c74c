"""Lens intrinsics from a ChArUco board, and a stereo camera's extrinsics.

The ZED 2 ships factory intrinsics and extrinsics; these functions check or replace them.
:func:`calibrate_intrinsics` takes views of a ChArUco board (cv2.aruco.CharucoDetector finds
its chessboard corners, which are sub-pixel accurate and identified by the markers between
them, so partial views count) and runs cv2.calibrateCamera (OpenCV model k1 k2 p1 p2 k3).
:func:`stereo_extrinsics` runs cv2.stereoCalibrate on simultaneous board views of both eyes
with their intrinsics fixed; :func:`stereo_from_ring` reads the same T_left_right off two
eyes' independent turntable-ring poses (a check needing no board).

Board frame (cv2.aruco's): origin at the chessboard's top-left corner, x along the columns,
y down the rows, z into the print.  T_left_right maps right-eye points into the left eye's
frame (the right eye's pose in the left's), metres, OpenCV axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.interfaces import CameraIntrinsics
from reconstruction.calibration import CalibrationError, aruco_dictionary


@dataclass(frozen=True)
class CharucoSpec:
    """The printed board: squares across × down, square and marker sides (m), dictionary."""

    squares_x: int = 8  # 35 inner corners on 28 × 21 cm: fits A4 landscape with margins
    squares_y: int = 6
    square: float = 0.035
    marker: float = 0.026
    dictionary: str = "DICT_4X4_50"

    def board(self) -> cv2.aruco.CharucoBoard:
        if not (self.squares_x >= 2 and self.squares_y >= 2 and 0 < self.marker < self.square):
            raise CalibrationError(f"bad ChArUco board {self}: need ≥ 2×2 squares and "
                                   f"0 < marker < square")
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square,
                                      self.marker, aruco_dictionary(self.dictionary))


CHARUCO = CharucoSpec()  # the station's board


@dataclass
class BoardView:
    ids: np.ndarray  # (N,) chessboard corner ids
    img_pts: np.ndarray  # (N, 2) px
    obj_pts: np.ndarray  # (N, 3) board frame, m


@dataclass
class IntrinsicsCalibration:
    intrinsics: CameraIntrinsics
    rms_px: float  # cv2.calibrateCamera's reprojection RMS
    views_used: list[int]  # indices of the images whose board was found
    views_skipped: list[int] = field(default_factory=list)
    per_view_rms_px: list[float] = field(default_factory=list)


def detect_board(image: np.ndarray, spec: CharucoSpec | None, *, min_corners: int = 6,
                 detector: cv2.aruco.CharucoDetector | None = None) -> BoardView | None:
    """The board's chessboard corners in one image (None if fewer than ``min_corners``);
    ``detector`` (and its board) replaces ``spec`` when given."""
    board = spec.board() if detector is None else detector.getBoard()
    det = detector or cv2.aruco.CharucoDetector(board)
    img = np.asarray(image)
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    corners, ids, _, _ = det.detectBoard(gray)
    if ids is None or len(ids) < min_corners:
        return None
    obj, imgp = board.matchImagePoints(corners, ids)
    return BoardView(ids.ravel().astype(int), imgp.reshape(-1, 2).astype(np.float64),
                     obj.reshape(-1, 3).astype(np.float64))


def calibrate_intrinsics(images: list[np.ndarray], spec: CharucoSpec = CHARUCO, *,
                         min_corners: int = 6, min_views: int = 4,
                         flags: int = 0) -> IntrinsicsCalibration:
    """cv2.calibrateCamera on every image that shows at least ``min_corners`` board corners."""
    if not images:
        raise CalibrationError("no images given")
    h, w = np.asarray(images[0]).shape[:2]
    board = spec.board()
    det = cv2.aruco.CharucoDetector(board)
    views, used, skipped = [], [], []
    for i, img in enumerate(images):
        if np.asarray(img).shape[:2] != (h, w):
            raise CalibrationError(f"image {i} is {np.asarray(img).shape[1]}×"
                                   f"{np.asarray(img).shape[0]}, image 0 is {w}×{h}")
        v = detect_board(img, spec, min_corners=min_corners, detector=det)
        if v is None or _collinear(v.obj_pts):
            skipped.append(i)
            continue
        views.append(v)
        used.append(i)
    if len(views) < min_views:
        raise CalibrationError(f"the ChArUco board was found in {len(views)} of {len(images)} "
                               f"images (≥ {min_corners} corners); need at least {min_views}")
    obj = [v.obj_pts.astype(np.float32) for v in views]
    img = [v.img_pts.astype(np.float32) for v in views]
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags)
    d = np.zeros(5)
    d[:min(5, dist.size)] = dist.ravel()[:5]
    intr = CameraIntrinsics(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                            float(K[1, 2]), tuple(float(x) for x in d))
    per_view = []
    for o, p, r, t in zip(obj, img, rvecs, tvecs, strict=True):
        q, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((q.reshape(-1, 2) - p) ** 2, axis=1)))))
    return IntrinsicsCalibration(intr, float(rms), used, skipped, per_view)


def _collinear(obj: np.ndarray) -> bool:
    """Corners all on one line give no homography (cv2 rejects them)."""
    c = obj[:, :2] - obj[:, :2].mean(0)
    return np.linalg.matrix_rank(c, tol=1e-6) < 2


def stereo_extrinsics(pairs: list[tuple[np.ndarray, np.ndarray]], K_left: CameraIntrinsics,
                      K_right: CameraIntrinsics, spec: CharucoSpec = CHARUCO, *,
                      min_common: int = 6, min_views: int = 3) -> tuple[np.ndarray, float]:
    """(T_left_right, RMS px) from simultaneous (left, right) board images, lenses fixed."""
    det = cv2.aruco.CharucoDetector(spec.board())
    obj, pl, pr = [], [], []
    for left, right in pairs:
        a = detect_board(left, spec, min_corners=min_common, detector=det)
        b = detect_board(right, spec, min_corners=min_common, detector=det)
        if a is None or b is None:
            continue
        common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
        if len(common) < min_common or _collinear(a.obj_pts[ia]):
            continue
        obj.append(a.obj_pts[ia].astype(np.float32))
        pl.append(a.img_pts[ia].astype(np.float32))
        pr.append(b.img_pts[ib].astype(np.float32))
    if len(obj) < min_views:
        raise CalibrationError(f"the board was seen by both eyes in {len(obj)} of {len(pairs)} "
                               f"pairs; need at least {min_views}")
    rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        obj, pl, pr, K_left.K, K_left.dist_coeffs, K_right.K, K_right.dist_coeffs,
        (K_left.width, K_left.height), flags=cv2.CALIB_FIX_INTRINSIC)
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = R, np.asarray(T).ravel()
    return np.linalg.inv(T_right_left), float(rms)


def stereo_from_ring(T_cam_turntable0: dict, left: str, right: str) -> np.ndarray:
    """T_left_right implied by two eyes' own ring poses (a scan calibrated without the tie)."""
    return T_cam_turntable0[left] @ np.linalg.inv(T_cam_turntable0[right])
