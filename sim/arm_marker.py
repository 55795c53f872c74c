"""The hand-eye calibration board on the simulated arm's flange, rendered by the inspection camera.

The board (``config/robots/calibration_board.yaml``) is one textured quad that follows the
flange: each render at the inspection site places it where the arm's joints put it.  Its TRUE
mount differs from the file's nominal pose by a small clamp error (seeded), which is what a
real clamp does and what the calibration has to find.  Evaluation reads the truth here.
"""

from __future__ import annotations

import functools

import numpy as np

from plans.hand_eye_board import CalibrationBoard, load_calibration_board
from sim import ids
from sim.plants.model import Material, Mesh
from sim.render.markers import PAPER
from sim.world import SimWorld

BOARD_ID = ids.TOOL + 50  # component id of the board's quad in the id images


def _texture(board: CalibrationBoard) -> np.ndarray:
    return _print(board.squares_x, board.squares_y, board.square, board.marker,
                  board.dictionary, board.first_id)


@functools.lru_cache(maxsize=8)
def _print(squares_x, squares_y, square, marker, dictionary, first_id,
           texels_per_square: int = 64) -> np.ndarray:
    """The print with one square of white margin, square (equal texel size both ways)."""
    board = CalibrationBoard(squares_x, squares_y, square, marker, dictionary, first_id, "",
                             np.eye(4))
    t = int(texels_per_square)
    img = board.cv_board().generateImage((board.squares_x * t, board.squares_y * t),
                                         marginSize=0, borderBits=1)
    side = max(board.squares_x, board.squares_y) + 2
    tex = np.full((side * t, side * t), 255, np.uint8)
    x0, y0 = (side - board.squares_x) * t // 2, (side - board.squares_y) * t // 2
    tex[y0:y0 + board.squares_y * t, x0:x0 + board.squares_x * t] = img
    tex.setflags(write=False)
    return tex


def board_part(board: CalibrationBoard, T_world_board: np.ndarray):
    """The board as a ``(mesh, id, material)`` RayScene part; printed face toward board −z."""
    tex = _texture(board)
    t = tex.shape[0] // (max(board.squares_x, board.squares_y) + 2)
    side = tex.shape[0] / t * board.square
    x0 = -((tex.shape[1] - board.squares_x * t) // 2) / t * board.square
    y0 = -((tex.shape[0] - board.squares_y * t) // 2) / t * board.square
    v = np.array([[x0, y0, 0.0], [x0 + side, y0, 0.0], [x0 + side, y0 + side, 0.0],
                  [x0, y0 + side, 0.0]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 3, 2], [0, 2, 1]])
    T = np.asarray(T_world_board, np.float64)
    mesh = Mesh(v @ T[:3, :3].T + T[:3, 3], faces, uv)
    mat = Material(kind="texture", color=PAPER, texture=tex, noise=0.0, specular=0.03,
                   pattern_seed=BOARD_ID)
    return mesh, BOARD_ID, mat


def _small_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    w = rng.normal(0.0, sigma_rad, 3)
    a = np.linalg.norm(w)
    if a < 1e-15:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


class ArmBoardMount:
    """The board clamped on ``arm``'s mount frame, drawn into ``world``'s scenes at ``site``."""

    def __init__(self, world: SimWorld, arm, site: str = "inspection",
                 board: CalibrationBoard | None = None, *, mount_error_m: float = 0.001,
                 mount_error_deg: float = 0.5, seed: int = 0):
        self.world, self.arm, self.site = world, arm, site
        self.board = board or load_calibration_board()
        rng = np.random.default_rng([int(seed), 7331])
        err = np.eye(4)
        err[:3, :3] = _small_rotation(rng, np.deg2rad(mount_error_deg) / np.sqrt(3))
        err[:3, 3] = rng.normal(0.0, mount_error_m / np.sqrt(3), 3)
        self.T_flange_board_true = self.board.T_flange_board @ err  # the truth: evaluation only
        self.mounted = True
        self._last_key = None
        _install_scene_source(world, site, self)

    def T_world_board(self) -> np.ndarray:
        return self.arm.frame_pose(self.board.mount_frame) @ self.T_flange_board_true

    def key(self) -> tuple:
        if not self.mounted:
            return ()
        return tuple(np.round(self.arm.frame_pose(self.board.mount_frame).ravel(), 9))

    def parts(self) -> list:
        return [board_part(self.board, self.T_world_board())] if self.mounted else []

    def unmount(self) -> None:
        """Take the board off (inspection): it is no longer drawn."""
        self.mounted = False


def _install_scene_source(world: SimWorld, site: str, mount: ArmBoardMount) -> None:
    """Make ``world``'s scenes at ``site`` include the board where the arm holds it now.

    SimWorld caches a scene per plate angle; the board moves with the arm, so the cached scene
    is dropped whenever the flange has moved since it was built.  (Done by wrapping this
    world's two methods; a scene-source hook in sim/world.py would be the clean way.)
    """
    parts_of, scene_of = world.scene_parts, world.scene

    def scene_parts(s):
        parts = parts_of(s)
        if s == site:
            parts = list(parts) + mount.parts()
        return parts

    def scene(s):
        if s == site:
            k = mount.key()
            if k != mount._last_key:
                world._scene_cache.pop(s, None)
                mount._last_key = k
        return scene_of(s)

    world.scene_parts = scene_parts
    world.scene = scene


def mount_calibration_board(station, board: CalibrationBoard | None = None, **kwargs
                            ) -> ArmBoardMount:
    """Clamp the calibration board on the station's arm (kept in ``station.extra``)."""
    if station.arm is None:
        raise ValueError("the station has no arm to hold the calibration board")
    old = station.extra.get("calibration_board")
    if old is not None:
        old.unmount()  # one board at a time: re-clamping replaces it
    mount = ArmBoardMount(station.world, station.arm, "inspection", board, **kwargs)
    station.extra["calibration_board"] = mount
    return mount
