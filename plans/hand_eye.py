"""Hand-eye (camera-to-robot) calibration at the inspection site: eye-to-hand, board on the flange.

The inspection camera is fixed; the arm holds the ChArUco board (``calibration_board.yaml``)
up to it at N joint configurations.  Each view gives T_cam_board by PnP; the arm's forward
kinematics gives T_base_flange.  Both unknowns — the camera in the robot base (T_base_cam) and
the board on the flange (T_flange_board, known only to the clamp's tolerance) — satisfy

    T_cam_board_i = T_cam_base · T_base_flange_i · T_flange_board

which is OpenCV's robot-world/hand-eye problem with the roles swapped (its "gripper" is our
base, its "base" our flange).  cv2.calibrateRobotWorldHandEye gives the closed form; a
least-squares refinement over every detected board corner (reprojection error, lens
distortion included) then gives the answer, since pixels, not PnP poses, are what was measured.

Motion: :func:`presentation_poses` picks configurations that show the board to where the
camera roughly is (the site file's camera box, looking at the turntable), collision-free
against the site and a keep-out cylinder around the plant; :func:`run_hand_eye` drives the
arm there through the ``drivers.Arm`` interface only (planned, timed, checked trajectories),
captures, and returns the arm to where it started.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from drivers.interfaces import Arm, Camera, CameraIntrinsics
from plans.approach import timed_and_checked
from plans.collision_world import CollisionWorld, cylinder_obstacle
from plans.errors import PlanningError
from plans.hand_eye_board import CalibrationBoard
from plans.kinematics import IKSolver
from plans.planner import JointPlanner, PlannerSettings
from reconstruction.intrinsics import detect_board as detect_board_corners

# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


class HandEyeError(RuntimeError):
    """Hand-eye calibration could not be done from what was given; the message says why."""


class TooFewPoses(HandEyeError):
    """Fewer usable board views than the fit needs."""

    def __init__(self, count: int, needed: int, detail: str = ""):
        super().__init__(f"hand-eye: {count} usable board view(s), need at least {needed}"
                         + (f" ({detail})" if detail else ""))
        self.count, self.needed = count, needed


class BoardNotSeen(HandEyeError):
    """The camera did not find the board in an image."""


# --------------------------------------------------------------------------------------
# Small geometry
# --------------------------------------------------------------------------------------


def _pose(R, t) -> np.ndarray:
    T = np.eye(4)
    R = np.asarray(R, np.float64)
    T[:3, :3] = cv2.Rodrigues(R.reshape(3))[0] if R.size == 3 else R
    T[:3, 3] = np.asarray(t, np.float64).reshape(3)
    return T


def _rvec(T: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].reshape(3)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error deg) between two poses."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), float(ang)


# --------------------------------------------------------------------------------------
# Board detection
# --------------------------------------------------------------------------------------


@dataclass
class BoardView:
    """The board in one image: its chessboard corners and the PnP pose they give."""

    corner_ids: np.ndarray  # (N,)
    img_pts: np.ndarray  # (N, 2) px, distorted image
    obj_pts: np.ndarray  # (N, 3) board frame
    T_cam_board: np.ndarray
    rms_px: float


def detect_board(image: np.ndarray, intrinsics: CameraIntrinsics, board: CalibrationBoard, *,
                 min_corners: int = 8) -> BoardView | None:
    """The board's pose in the camera, or None where fewer than ``min_corners`` were found."""
    corners = detect_board_corners(image, None, min_corners=min_corners,
                                   detector=cv2.aruco.CharucoDetector(board.cv_board()))
    if corners is None:
        return None
    cids, imgp, obj = corners.ids, corners.img_pts, corners.obj_pts
    K, dist = intrinsics.K, intrinsics.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, imgp, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, imgp, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - imgp) ** 2, axis=1))))
    return BoardView(cids.ravel().astype(int), imgp, obj, _pose(rvec, tvec), rms)


# --------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------


@dataclass
class HandEyeResult:
    T_base_cam: np.ndarray  # the camera in the robot base frame
    T_flange_board: np.ndarray  # the board on the flange (fitted)
    poses_used: int
    rms_px: float  # reprojection RMS of all corners after refinement (NaN without pixels)
    residual_mm: float  # RMS board-position disagreement between views (PnP vs chain)
    residual_deg: float
    closed_form: np.ndarray  # T_base_cam from cv2.calibrateRobotWorldHandEye, before refining
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict:
        return {"T_base_cam": np.round(self.T_base_cam, 7).tolist(),
                "T_flange_board": np.round(self.T_flange_board, 7).tolist(),
                "poses_used": self.poses_used, "rms_px": round(self.rms_px, 4),
                "residual_mm": round(self.residual_mm, 4),
                "residual_deg": round(self.residual_deg, 4), "notes": self.notes}


def _check_motion_diversity(T_base_flange: list[np.ndarray], min_deg: float) -> None:
    """Hand-eye needs rotations about at least two different axes (else it is degenerate)."""
    axes = []
    for A, B in zip(T_base_flange[:-1], T_base_flange[1:], strict=True):
        w = _rvec(np.linalg.inv(A) @ B)
        if np.degrees(np.linalg.norm(w)) >= min_deg:
            axes.append(w / np.linalg.norm(w))
    for i in range(len(axes)):
        for j in range(i + 1, len(axes)):
            if np.linalg.norm(np.cross(axes[i], axes[j])) > np.sin(np.radians(10)):
                return
    raise HandEyeError("hand-eye: the flange rotated about fewer than two distinct axes "
                       f"(by ≥ {min_deg}°) between views; the fit is degenerate")


def solve_hand_eye(T_base_flange: list[np.ndarray], T_cam_board: list[np.ndarray], *,
                   views: list[BoardView] | None = None,
                   intrinsics: CameraIntrinsics | None = None,
                   T_flange_board_guess: np.ndarray | None = None,
                   min_poses: int = 4, min_rotation_deg: float = 2.0) -> HandEyeResult:
    """T_base_cam and T_flange_board from paired flange poses and board poses.

    With ``views`` (the detections behind ``T_cam_board``) and ``intrinsics`` the closed form
    is refined on the corners' reprojection error; without, on the pose residuals.
    """
    n = len(T_base_flange)
    if n != len(T_cam_board):
        raise HandEyeError(f"hand-eye: {n} flange poses but {len(T_cam_board)} board poses")
    if n < min_poses:
        raise TooFewPoses(n, min_poses)
    for name, Ts in (("T_base_flange", T_base_flange), ("T_cam_board", T_cam_board)):
        for k, T in enumerate(Ts):
            T = np.asarray(T, np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(
                    T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6):
                raise HandEyeError(f"hand-eye: {name}[{k}] is not a rigid 4×4 transform")
    _check_motion_diversity(list(T_base_flange), min_rotation_deg)
    R_bf = [np.ascontiguousarray(T[:3, :3]) for T in T_base_flange]
    t_bf = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_base_flange]
    R_cb = [np.ascontiguousarray(T[:3, :3]) for T in T_cam_board]
    t_cb = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_cam_board]
    # OpenCV's roles: world = our board, gripper = our base, base = our flange
    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        R_cb, t_cb, R_bf, t_bf, method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
    T_cam_base0 = _pose(R_gc, t_gc)
    T_flange_board0 = np.linalg.inv(_pose(R_bw, t_bw))
    notes = []
    if T_flange_board_guess is not None:
        dp, da = pose_error(T_flange_board0, T_flange_board_guess)
        notes.append(f"closed-form board mount is {dp * 1000:.1f} mm / {da:.2f}° from nominal")

    x0 = np.r_[_rvec(T_cam_base0), T_cam_base0[:3, 3], _rvec(T_flange_board0),
               T_flange_board0[:3, 3]]

    def unpack(x):
        return _pose(x[:3], x[3:6]), _pose(x[6:9], x[9:12])

    if views is not None and intrinsics is not None:
        if len(views) != n:
            raise HandEyeError(f"hand-eye: {len(views)} board views for {n} poses")
        K, dist = intrinsics.K, intrinsics.dist_coeffs

        def res(x):
            T_cb, T_fb = unpack(x)
            out = []
            for T_bf, v in zip(T_base_flange, views, strict=True):
                T = T_cb @ T_bf @ T_fb
                px, _ = cv2.projectPoints(v.obj_pts, _rvec(T), T[:3, 3], K, dist)
                out.append((px.reshape(-1, 2) - v.img_pts).ravel())
            return np.concatenate(out)
    else:
        def res(x):  # poses only: 1 mm ≙ 1°/20 in weight
            T_cb, T_fb = unpack(x)
            out = []
            for T_bf, T_m in zip(T_base_flange, T_cam_board, strict=True):
                D = np.linalg.inv(T_m) @ T_cb @ T_bf @ T_fb
                out.append(np.r_[D[:3, 3] * 1000.0, np.degrees(_rvec(D)) * 20.0])
            return np.concatenate(out)

    sol = least_squares(res, x0, method="lm", x_scale="jac")
    T_cam_base, T_flange_board = unpack(sol.x)
    rms_px = float("nan")
    if views is not None and intrinsics is not None:
        r = sol.fun.reshape(-1, 2)
        rms_px = float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))
    dps, das = [], []
    for T_bf, T_m in zip(T_base_flange, T_cam_board, strict=True):
        dp, da = pose_error(T_cam_base @ T_bf @ T_flange_board, T_m)
        dps.append(dp)
        das.append(da)
    return HandEyeResult(np.linalg.inv(T_cam_base), T_flange_board, n, rms_px,
                         float(np.sqrt(np.mean(np.square(dps)))) * 1000.0,
                         float(np.sqrt(np.mean(np.square(das)))), np.linalg.inv(T_cam_base0),
                         notes)


# --------------------------------------------------------------------------------------
# Where to hold the board
# --------------------------------------------------------------------------------------


def look_at(eye, target) -> np.ndarray:
    """T_world_cam of an OpenCV camera at ``eye`` looking at ``target``, image y down."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    y = np.array([0.0, 0.0, -1.0]) - z * -z[2]
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    T[:3, 3] = eye
    return T


def camera_guess(world: CollisionWorld, turntable_position, *, box: str = "brio-camera",
                 look_height: float = 0.2) -> np.ndarray:
    """A rough T_world_cam: the site file's camera box centre, looking at the plant (the
    inspection camera's job).  Only used to aim the board; the calibration finds the truth."""
    try:
        o = world.obstacle(box)
    except (KeyError, ValueError, StopIteration):
        raise HandEyeError(f"hand-eye: the site has no obstacle {box!r} saying where the "
                           f"camera roughly is") from None
    eye = (o.lo + o.hi) / 2
    return look_at(eye, np.asarray(turntable_position, float) + [0.0, 0.0, look_height])


def keep_out_plant(world: CollisionWorld, turntable_position, radius: float = 0.22,
                   height: float = 0.6, name: str = "plant-keep-out") -> None:
    """A solid cylinder over the turntable the arm must not enter while calibrating."""
    if not any(o.name == name for o in world.obstacles):
        p = np.asarray(turntable_position, float)
        world.add(cylinder_obstacle(name, p[:2], radius, p[2], p[2] + height))


def _board_visible(T_cam_board: np.ndarray, board: CalibrationBoard, K: CameraIntrinsics,
                   margin_px: float, max_tilt_deg: float) -> bool:
    P = board.corners_board()
    pts = P @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
    if np.any(pts[:, 2] < 0.1):
        return False
    uv = pts[:, :2] / pts[:, 2:] * [K.fx, K.fy] + [K.cx, K.cy]
    if np.any(uv < margin_px) or np.any(uv[:, 0] > K.width - margin_px) or \
            np.any(uv[:, 1] > K.height - margin_px):
        return False
    view = -T_cam_board[:3, 3] / np.linalg.norm(T_cam_board[:3, 3])  # board → camera
    facing = -T_cam_board[:3, 2]  # the printed face's normal
    return float(view @ facing) >= np.cos(np.radians(max_tilt_deg))


def presentation_poses(world: CollisionWorld, ik: IKSolver, board: CalibrationBoard,
                       T_world_cam_guess: np.ndarray, intrinsics: CameraIntrinsics,
                       q_start: np.ndarray, *, count: int = 10, distance=(0.24, 0.34),
                       tilt_deg: float = 25.0, margin_px: float = 90.0, seed: int = 0,
                       max_tries: int = 300) -> list[np.ndarray]:
    """Up to ``count`` valid joint configurations that show the board to the camera guess.

    Board targets are drawn in the guessed camera frame (in its view cone, ``distance`` m
    away, facing it within ``tilt_deg``), solved by IK from ``q_start``, kept when
    collision-free in ``world``; returned in a short-hop order starting near ``q_start``.
    """
    rng = np.random.default_rng(seed)
    robot = world.robot
    T_fl_tcp = robot.tool["T_flange_tcp"]
    c_board = np.array([board.squares_x * board.square / 2, board.squares_y * board.square / 2,
                        0.0])
    out: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(out) >= count:
            break
        d = rng.uniform(*distance)
        u = rng.uniform(0.15, 0.85) * intrinsics.width
        v = rng.uniform(0.2, 0.8) * intrinsics.height
        ray = np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy,
                        1.0])
        p_cam = ray / np.linalg.norm(ray) * d
        z = p_cam / np.linalg.norm(p_cam)  # board z (into the print) points away from the camera
        axis = rng.normal(size=3)
        axis -= z * (axis @ z)
        axis /= np.linalg.norm(axis)
        z = cv2.Rodrigues(axis * np.radians(rng.uniform(0.3, 1.0) * tilt_deg))[0] @ z
        x = np.cross(rng.normal(size=3), z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        T_cam_board = _pose(R, p_cam - R @ c_board)
        if not _board_visible(T_cam_board, board, intrinsics, margin_px, tilt_deg + 10):
            continue
        T_world_tcp = (T_world_cam_guess @ T_cam_board @ np.linalg.inv(board.T_flange_board)
                       @ T_fl_tcp)
        try:
            q = ik.solve(T_world_tcp, q_start, restarts=6, accept=world.is_valid).q
        except PlanningError:
            continue
        if all(np.max(np.abs(q - p)) > np.radians(3) for p in out):
            out.append(q)
    order, left, cur = [], list(range(len(out))), np.asarray(q_start, float)
    while left:
        k = min(left, key=lambda i: np.linalg.norm(out[i] - cur))
        order.append(out[k])
        cur = out[k]
        left.remove(k)
    return order


# --------------------------------------------------------------------------------------
# The routine
# --------------------------------------------------------------------------------------


@dataclass
class HandEyeRun:
    result: HandEyeResult
    configurations: list[np.ndarray]  # each one asked for, as measured where it was reached
    seen: list[bool]  # whether the board was found there
    board_views: list[BoardView | None]


def run_hand_eye(arm: Arm, camera: Camera, world: CollisionWorld, board: CalibrationBoard,
                 configurations: list[np.ndarray], *, min_poses: int = 4,
                 execute=None, capture=None, planning_time_s: float = 3.0) -> HandEyeRun:
    """Visit ``configurations``, capture and detect the board at each, fit, go back.

    Every move is planned in ``world`` (direct when the straight line is free), timed with the
    arm's own limits and checked again once timed, then sent through ``arm.execute`` (or the
    ``execute(trajectory)`` callable given, e.g. the station's journaled device bus); frames
    through ``camera.capture`` (or ``capture()``).  Ends where it began.
    """
    execute = execute or (lambda traj: arm.execute(traj))
    capture = capture or camera.capture
    planner = JointPlanner(world, PlannerSettings(time_limit=planning_time_s))
    q_home = np.asarray(arm.joint_positions(), float)

    def move_to(q_goal):
        q_now = np.asarray(arm.joint_positions(), float)
        if np.max(np.abs(q_goal - q_now)) < 1e-6:
            return
        path = planner.plan(q_now, q_goal)
        traj = timed_and_checked(world, path.waypoints, arm.limits, frozenset(), None, None,
                                 planner.settings.step)
        execute(traj)

    notes = []

    K = camera.intrinsics
    flange, views, seen, T_bf, used = [], [], [], [], []
    try:
        for k, q in enumerate(configurations):
            try:
                move_to(np.asarray(q, float))
            except PlanningError as e:  # skip this view; the fit needs only min_poses of them
                notes.append(f"configuration {k} skipped: {e}")
                views.append(None)
                seen.append(False)
                flange.append(np.asarray(q, float))
                continue
            frame = capture()
            v = detect_board(frame.image, K, board)
            q_meas = np.asarray(arm.joint_positions(), float)
            views.append(v)
            seen.append(v is not None)
            if v is not None:
                T_bf.append(world.robot.fk_base(q_meas, board.mount_frame).homogeneous)
                used.append(v)
            flange.append(q_meas)
    finally:
        move_to(q_home)
    if not used:
        raise BoardNotSeen(f"hand-eye: {camera.name} found the calibration board in none of "
                           f"{len(configurations)} views (is it mounted?)")
    if len(used) < min_poses:
        raise TooFewPoses(len(used), min_poses,
                          f"board found in {len(used)} of {len(configurations)} views")
    result = solve_hand_eye(T_bf, [v.T_cam_board for v in used], views=used, intrinsics=K,
                            T_flange_board_guess=board.T_flange_board, min_poses=min_poses)
    result.notes += notes
    return HandEyeRun(result, flange, seen, views)


def hand_eye_at_site(arm: Arm, camera: Camera, site, board: CalibrationBoard, *,
                     poses: int = 10, seed: int = 0, keep_out_radius: float = 0.22,
                     execute=None, capture=None, planning_time_s: float | None = None
                     ) -> HandEyeRun:
    """The whole routine at the inspection site (``plans.site.InspectionSite``): a collision
    world with a keep-out cylinder over the plate, the camera guessed from the site's camera
    box, ``poses`` board presentations from where the arm is, then :func:`run_hand_eye`
    (``planning_time_s`` per move: give a loaded station PC more than the default)."""
    from plans.robot_model import RobotModel

    robot = RobotModel(T_world_base=site.T_world_base)
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           self_clearance=site.self_clearance, workspace=site.workspace)
    keep_out_plant(world, site.turntable_position, radius=keep_out_radius)
    qs = presentation_poses(world, IKSolver(robot, seed=seed), board,
                            camera_guess(world, site.turntable_position), camera.intrinsics,
                            np.asarray(arm.joint_positions(), float), count=poses, seed=seed)
    if len(qs) < 4:
        raise TooFewPoses(len(qs), 4, "the pose search found too few collision-free "
                                      "configurations showing the board")
    budget = {} if planning_time_s is None else {"planning_time_s": planning_time_s}
    return run_hand_eye(arm, camera, world, board, qs, execute=execute, capture=capture,
                        **budget)


def write_hand_eye(result: HandEyeResult, path) -> None:
    """``result.summary()`` as JSON (T_base_cam is what registration reads back)."""
    import json
    from pathlib import Path

    Path(path).write_text(json.dumps(result.summary(), indent=2) + "\n")


def read_T_base_cam(path) -> np.ndarray:
    """T_base_cam from a file :func:`write_hand_eye` wrote."""
    import json
    from pathlib import Path

    p = Path(path)
    try:
        T = np.asarray(json.loads(p.read_text())["T_base_cam"], np.float64)
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no hand-eye calibration file") from None
    except (KeyError, ValueError, TypeError) as e:
        raise HandEyeError(f"{p}: no usable T_base_cam ({e})") from None
    if T.shape != (4, 4) or not np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-5):
        raise HandEyeError(f"{p}: T_base_cam is not a rigid 4×4 transform")
    return T
