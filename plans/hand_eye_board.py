"""The hand-eye calibration board (``config/robots/calibration_board.yaml``): its print and mount.

Why its own module: the controller (board detection, the hand-eye fit) and the simulator (which
renders the board on the flange) must read the same facts from one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from drivers.config_files import config_path


class BoardConfigError(ValueError):
    """The board file cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class CalibrationBoard:
    """A ChArUco board: ``squares_x`` × ``squares_y`` squares of ``square`` m, markers of
    ``marker`` m with ids ``first_id`` …, and its nominal pose on the flange."""

    squares_x: int
    squares_y: int
    square: float
    marker: float
    dictionary: str
    first_id: int
    mount_frame: str
    T_flange_board: np.ndarray  # nominal (the clamp's drawing); the fit finds the true one

    @property
    def marker_ids(self) -> np.ndarray:
        n = (self.squares_x * self.squares_y) // 2
        return np.arange(self.first_id, self.first_id + n, dtype=np.int32)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        d = getattr(cv2.aruco, self.dictionary, None)
        if not isinstance(d, int):
            raise BoardConfigError(f"unknown ArUco dictionary {self.dictionary!r}")
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square, self.marker,
                                      cv2.aruco.getPredefinedDictionary(d), self.marker_ids)

    def corners_board(self) -> np.ndarray:
        """The chessboard's inner corners (N, 3) in the board frame, indexed by corner id."""
        return np.asarray(self.cv_board().getChessboardCorners(), np.float64).reshape(-1, 3)


def load_calibration_board(path: Path | str | None = None) -> CalibrationBoard:
    p = Path(path) if path is not None else config_path("robots", "calibration_board.yaml")
    try:
        cfg = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no calibration board file") from None
    if not isinstance(cfg, dict):
        raise BoardConfigError(f"{p}: expected a mapping of board fields")

    def need(key, kind):
        if key not in cfg:
            raise BoardConfigError(f"{p}: missing field {key!r}")
        try:
            return kind(cfg[key])
        except (TypeError, ValueError):
            raise BoardConfigError(f"{p}: {key}: expected {kind.__name__}, got "
                                   f"{cfg[key]!r}") from None

    T = np.asarray(cfg.get("T_flange_board"), dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9) \
            or not np.allclose(T[3], [0, 0, 0, 1]):
        raise BoardConfigError(f"{p}: T_flange_board must be a 4×4 rigid transform")
    board = CalibrationBoard(need("squares_x", int), need("squares_y", int),
                             need("square", float), need("marker", float),
                             need("dictionary", str), need("first_id", int),
                             str(cfg.get("mount_frame", "gripper_r_base")), T)
    if not (board.squares_x >= 3 and board.squares_y >= 3 and 0 < board.marker < board.square):
        raise BoardConfigError(f"{p}: need ≥ 3×3 squares and 0 < marker < square")
    board.cv_board()  # the dictionary must hold the ids
    return board
