"""Camera-to-turntable calibration from the turntable's ArUco ring, and the plant's frame.

The paper finds one camera pose per view (PnP on the markers that view shows) and drops the
views where no marker was found.  Here each eye is static and the plate turns by known
angles θ_k, so every view of one eye obeys

    T_cam_turntable(θ_k) = T_cam_turntable0 · Rz(θ_k + δ_k)

with one pose ``T_cam_turntable0`` per eye and one small correction δ_k per stop (the
turntable lands within its repeatability, ±0.1°; δ_k is shared by all eyes at that stop and
kept small by a prior of that size).  All detections of all stops and all eyes are fitted
jointly (Levenberg–Marquardt on reprojection error, lens distortion included), so a view whose
markers are hidden (by the plant, say) still gets its pose from the fit: nothing is dropped.

The plant frame W (origin at the pot's bottom centre, z up = turntable z, the pot marker facing
W's −y) is fitted in the turntable frame from every detection of the pot marker, with the
camera poses above held fixed: :func:`estimate_plant_frame`.

Frames: T_a_b maps points from frame b into frame a (4×4, metres); OpenCV camera frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.interfaces import CameraIntrinsics, Frame
from reconstruction.marker_layout import (
    POT_MARKER,
    TURNTABLE_RING,
    PlantMarker,
    TurntableMarkerRing,
    marker_corners_local,
)

# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


class CalibrationError(RuntimeError):
    """Calibration could not be done from what was given; the message says why."""


class TooFewDetections(CalibrationError):
    """An eye (or the plant marker) was seen too rarely to fit a pose."""

    def __init__(self, what: str, count: int, needed: int, detail: str = ""):
        super().__init__(
            f"{what}: {count} marker detection(s), need at least {needed}"
            + (f" ({detail})" if detail else "")
        )
        self.what = what
        self.count = count
        self.needed = needed


# --------------------------------------------------------------------------------------
# Small geometry helpers
# --------------------------------------------------------------------------------------


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def pose_from_rt(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).reshape(3)
    return T


def rt_from_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0].reshape(3), T[:3, 3].copy()


def _transform(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def _project(pts: np.ndarray, rvec, tvec, K: CameraIntrinsics) -> np.ndarray:
    px, _ = cv2.projectPoints(
        np.ascontiguousarray(pts, np.float64).reshape(-1, 1, 3),
        np.asarray(rvec, np.float64),
        np.asarray(tvec, np.float64),
        K.K,
        K.dist_coeffs,
    )
    return px.reshape(-1, 2)


def _shrink(q: np.ndarray, b: float) -> np.ndarray:
    """Projected marker corners (4 per marker) moved ``b`` px toward each marker's centre:
    the small inward bias of cv2.aruco's sub-pixel corners, which otherwise tilts poses."""
    if b == 0.0:
        return q
    q4 = q.reshape(-1, 4, 2)
    u = q4 - q4.mean(axis=1, keepdims=True)
    u /= np.maximum(np.linalg.norm(u, axis=2, keepdims=True), 1e-9)
    return (q4 - b * u).reshape(-1, 2)


def _rms(r: np.ndarray) -> float:
    r = np.asarray(r).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else float("nan")


# --------------------------------------------------------------------------------------
# Detection
# --------------------------------------------------------------------------------------


def aruco_dictionary(name: str):
    code = getattr(cv2.aruco, str(name), None)
    if not str(name).startswith("DICT_") or not isinstance(code, int):
        raise CalibrationError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(code)


def make_detector(dictionary: str) -> cv2.aruco.ArucoDetector:
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMinAccuracy = 0.01
    params.cornerRefinementMaxIterations = 50
    return cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)


def detect_markers(image_rgb: np.ndarray, detector: cv2.aruco.ArucoDetector) -> dict:
    """marker id → its 4 corners (4, 2) in pixels (distorted image, cv2.aruco order)."""
    img = np.asarray(image_rgb)
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
    corners, found, _ = detector.detectMarkers(gray)
    if found is None:
        return {}
    out: dict[int, np.ndarray] = {}
    for i, c in zip(found.ravel(), corners, strict=True):
        out.setdefault(int(i), c.reshape(4, 2).astype(np.float64))  # a duplicate id: keep first
    return out


def ring_board(layout: TurntableMarkerRing) -> cv2.aruco.Board:
    """The turntable ring as a cv2.aruco Board, object points in the turntable frame."""
    obj = [layout.corners_turntable(i).astype(np.float32) for i in layout.ids]
    return cv2.aruco.Board(obj, aruco_dictionary(layout.dictionary), np.array(layout.ids))


# --------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------


@dataclass
class ViewObservation:
    """What one eye saw at one stop."""

    eye: str
    stop: int
    angle: float  # commanded / encoder angle, radians
    markers: dict  # every detected id → corners (4, 2) px
    obj_pts: np.ndarray  # (N, 3) ring corners in the turntable frame
    img_pts: np.ndarray  # (N, 2) their detections, px
    ring_ids: list[int]
    T_cam_turntable_single: np.ndarray | None = None  # this view's own PnP (paper-style)
    single_rms_px: float = float("nan")
    used: bool = False  # in the joint fit (False: no ring marker, or rejected as outlier)


@dataclass
class ScanCalibration:
    layout: TurntableMarkerRing
    intrinsics: dict  # eye → CameraIntrinsics
    angles: dict  # stop → commanded angle (rad)
    T_cam_turntable0: dict  # eye → 4×4
    stop_correction: dict  # stop → δ_k (rad), fitted plate-angle error
    stop_observed: dict  # stop → whether any eye saw a ring marker there
    observations: dict  # (eye, stop) → ViewObservation
    rms_px: dict  # eye → reprojection RMS over all its used detections
    rms_px_view: dict  # (eye, stop) → RMS, NaN where nothing was detected
    corner_bias_px: float = 0.0  # fitted inward bias of detected corners (shared)
    T_turntable_plant: np.ndarray | None = None
    plant: PlantFrameEstimate | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def eyes(self) -> list[str]:
        return list(self.T_cam_turntable0)

    @property
    def stops(self) -> list[int]:
        return sorted(self.angles)

    def detected(self, eye: str, stop: int) -> bool:
        """True where this view's own ring detections entered the fit; False: pose derived."""
        return self.observations[(eye, stop)].used

    def derived(self, eye: str, stop: int) -> bool:
        return not self.detected(eye, stop)

    @property
    def views_total(self) -> int:
        return len(self.observations)

    @property
    def views_kept(self) -> int:
        """Views with a pose: all of them (missing detections are derived from the fit)."""
        return len(self.observations)

    @property
    def views_paper_rule(self) -> int:
        """Views the paper's drop-on-miss rule keeps: ≥ 1 ring marker detected."""
        return sum(bool(o.ring_ids) for o in self.observations.values())

    def T_cam_turntable(self, eye: str, angle: float) -> np.ndarray:
        """The eye's pose relative to the plate at (true) plate angle ``angle``."""
        return self.T_cam_turntable0[eye] @ rot_z(angle)

    def T_cam_turntable_at_stop(self, eye: str, stop: int) -> np.ndarray:
        """At a calibrated stop: commanded angle plus the fitted landing error δ_k."""
        return self.T_cam_turntable(eye, self.angles[stop] + self.stop_correction.get(stop, 0.0))

    def T_turntable_cam_at_stop(self, eye: str, stop: int) -> np.ndarray:
        return np.linalg.inv(self.T_cam_turntable_at_stop(eye, stop))

    def T_plant_cam(self, eye: str, stop: int) -> np.ndarray:
        """Camera pose in the plant frame W at a stop (what a dataset's transforms hold)."""
        if self.T_turntable_plant is None:
            raise CalibrationError("no plant frame yet: call estimate_plant_frame() first")
        return np.linalg.inv(self.T_turntable_plant) @ self.T_turntable_cam_at_stop(eye, stop)

    def T_plant_cam_at_angle(self, eye: str, angle: float) -> np.ndarray:
        if self.T_turntable_plant is None:
            raise CalibrationError("no plant frame yet: call estimate_plant_frame() first")
        return np.linalg.inv(self.T_turntable_plant) @ np.linalg.inv(
            self.T_cam_turntable(eye, angle)
        )

    def summary(self) -> dict:
        return {
            "eyes": {
                e: {
                    "rms_px": round(self.rms_px[e], 4),
                    "views_detected": sum(self.detected(e, k) for k in self.stops),
                    "views_derived": sum(self.derived(e, k) for k in self.stops),
                }
                for e in self.eyes
            },
            "views_total": self.views_total,
            "views_kept": self.views_kept,
            "views_paper_rule": self.views_paper_rule,
            "stop_correction_deg": {
                k: round(float(np.rad2deg(v)), 4) for k, v in self.stop_correction.items()
            },
        }


@dataclass
class PlantFrameEstimate:
    T_turntable_plant: np.ndarray
    T_turntable_marker: np.ndarray
    views_used: int
    views_rejected: int
    rms_px: float
    corner_bias_px: float = 0.0  # fitted inward shift of detected corners


# --------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------


def _observe(
    frames_by_stop: dict, angles: dict, intrinsics: dict, layout: TurntableMarkerRing,
    detector,
) -> dict:
    obs: dict = {}
    ring = set(layout.ids)
    for stop, frames in frames_by_stop.items():
        if stop not in angles:
            raise CalibrationError(f"stop {stop} has frames but no angle")
        for fr in frames:
            if not isinstance(fr, Frame):
                raise CalibrationError(f"stop {stop}: expected Frame, got {type(fr).__name__}")
            if fr.camera not in intrinsics:
                raise CalibrationError(
                    f"stop {stop}: no intrinsics for eye {fr.camera!r} "
                    f"(have {sorted(intrinsics)})"
                )
            if (fr.camera, stop) in obs:
                raise CalibrationError(f"stop {stop}: two frames from eye {fr.camera!r}")
            markers = detect_markers(fr.image, detector)
            ids = sorted(i for i in markers if i in ring)
            obj = np.concatenate([layout.corners_turntable(i) for i in ids]) if ids else np.zeros(
                (0, 3))
            img = np.concatenate([markers[i] for i in ids]) if ids else np.zeros((0, 2))
            obs[(fr.camera, stop)] = ViewObservation(
                fr.camera, stop, float(angles[stop]), markers, obj, img, ids
            )
    return obs


def _single_view_pnp(o: ViewObservation, K: CameraIntrinsics) -> None:
    if not o.ring_ids:
        return
    flag = cv2.SOLVEPNP_IPPE if len(o.ring_ids) == 1 else cv2.SOLVEPNP_SQPNP
    ok, rvec, tvec = cv2.solvePnP(o.obj_pts, o.img_pts, K.K, K.dist_coeffs, flags=flag)
    if not ok:
        return
    rvec, tvec = cv2.solvePnPRefineLM(o.obj_pts, o.img_pts, K.K, K.dist_coeffs, rvec, tvec)
    o.T_cam_turntable_single = pose_from_rt(rvec, tvec)
    o.single_rms_px = _rms(_project(o.obj_pts, rvec, tvec, K) - o.img_pts)


def _eye_initial_pose(views: list[ViewObservation], K: CameraIntrinsics) -> np.ndarray:
    """One stacked PnP: every stop's points rotated into the plate-at-zero frame."""
    obj = np.concatenate([_transform(rot_z(o.angle), o.obj_pts) for o in views])
    img = np.concatenate([o.img_pts for o in views])
    ok, rvec, tvec = cv2.solvePnP(obj, img, K.K, K.dist_coeffs, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise CalibrationError(f"{views[0].eye}: PnP on {len(img)} stacked points failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K.K, K.dist_coeffs, rvec, tvec)
    return pose_from_rt(rvec, tvec)


def _joint_fit(
    eyes: list[str], stops: list[int], used: list[ViewObservation], intrinsics: dict,
    init: dict, *, fit_stop_angles: bool, sigma_angle: float, sigma_px: float,
    fit_corner_bias: bool, iterations: int = 30,
):
    """LM over per-eye poses (6 each) and per-stop angle errors (1 each, Gaussian prior)."""
    ei = {e: i for i, e in enumerate(eyes)}
    si = {k: i for i, k in enumerate(stops)}
    n_e = 6 * len(eyes)
    n_s = n_e + (len(stops) if fit_stop_angles else 0)
    n_p = n_s + 1  # last: the detector's inward corner bias, px, shared by all views
    p = np.zeros(n_p)
    for e in eyes:
        r, t = rt_from_pose(init[e])
        p[6 * ei[e]: 6 * ei[e] + 6] = np.r_[r, t]

    def block(o: ViewObservation, pe: np.ndarray, d: float, b: float) -> np.ndarray:
        pts = _transform(rot_z(o.angle + d), o.obj_pts)
        q = _shrink(_project(pts, pe[:3], pe[3:], intrinsics[o.eye]), b)
        return (q - o.img_pts).ravel()

    def residuals(p):
        rs = []
        for o in used:
            d = p[n_e + si[o.stop]] if fit_stop_angles else 0.0
            rs.append(block(o, p[6 * ei[o.eye]: 6 * ei[o.eye] + 6], d, p[-1]))
        if fit_stop_angles:
            rs.append(p[n_e:n_s] / sigma_angle * sigma_px)
        return np.concatenate(rs)

    def jacobian(p):
        rows = []
        h = 1e-6
        for o in used:
            j0 = 6 * ei[o.eye]
            pe = p[j0: j0 + 6]
            d = p[n_e + si[o.stop]] if fit_stop_angles else 0.0
            J = np.zeros((2 * len(o.obj_pts), n_p))
            b = p[-1] if fit_corner_bias else 0.0
            for c in range(6):
                dp = np.zeros(6)
                dp[c] = h
                J[:, j0 + c] = (block(o, pe + dp, d, b) - block(o, pe - dp, d, b)) / (2 * h)
            if fit_stop_angles:
                J[:, n_e + si[o.stop]] = (
                    block(o, pe, d + h, b) - block(o, pe, d - h, b)) / (2 * h)
            if fit_corner_bias:
                J[:, -1] = (block(o, pe, d, b + h) - block(o, pe, d, b - h)) / (2 * h)
            rows.append(J)
        if fit_stop_angles:
            Jp = np.zeros((len(stops), n_p))
            Jp[:, n_e:n_s] = np.eye(len(stops)) * (sigma_px / sigma_angle)
            rows.append(Jp)
        return np.concatenate(rows)

    r = residuals(p)
    cost = r @ r
    lam = 1e-3
    for _ in range(iterations):
        J = jacobian(p)
        A, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
            p_new = p + step
            r_new = residuals(p_new)
            c_new = r_new @ r_new
            if c_new < cost:
                p, r, improved = p_new, r_new, True
                rel = (cost - c_new) / max(cost, 1e-30)
                cost = c_new
                lam = max(lam / 10, 1e-9)
                break
            lam *= 10
        if not improved or rel < 1e-10:
            break
    poses = {e: pose_from_rt(p[6 * ei[e]: 6 * ei[e] + 3], p[6 * ei[e] + 3: 6 * ei[e] + 6])
             for e in eyes}
    corr = {k: (float(p[n_e + si[k]]) if fit_stop_angles else 0.0) for k in stops}
    return poses, corr, float(p[-1])


def calibrate_scan(
    frames_by_stop: dict[int, list[Frame]],
    angles: dict[int, float],
    intrinsics: dict[str, CameraIntrinsics],
    layout: TurntableMarkerRing = TURNTABLE_RING,
    *,
    min_markers_per_eye: int = 3,
    fit_stop_angles: bool = True,
    repeatability: float = np.deg2rad(0.1),
    outlier_px: float = 3.0,
    fit_corner_bias: bool = True,
) -> ScanCalibration:
    """Fit every eye's static pose to the plate from all its ring detections at all stops.

    ``frames_by_stop``: stop index → the frames every eye took there; ``angles``: stop → the
    commanded (encoder) plate angle in radians; ``intrinsics``: eye name → its lens (the
    device's, used for undistortion).  An eye with fewer than ``min_markers_per_eye`` ring
    marker detections over the whole scan raises :class:`TooFewDetections`.  With
    ``fit_stop_angles`` each stop also gets a landing-error δ_k (prior σ = repeatability/3).
    """
    if not frames_by_stop:
        raise CalibrationError("no frames given")
    detector = make_detector(layout.dictionary)
    obs = _observe(frames_by_stop, angles, intrinsics, layout, detector)
    eyes = sorted({e for e, _ in obs})
    stops = sorted(frames_by_stop)
    for e in eyes:
        missing = [k for k in stops if (e, k) not in obs]
        if missing:
            raise CalibrationError(f"eye {e!r} has no frame at stop(s) {missing}")
    for o in obs.values():
        _single_view_pnp(o, intrinsics[o.eye])

    init = {}
    for e in eyes:
        views = [obs[(e, k)] for k in stops if obs[(e, k)].ring_ids]
        n = sum(len(o.ring_ids) for o in views)
        if n < min_markers_per_eye:
            raise TooFewDetections(
                f"eye {e!r}", n, min_markers_per_eye,
                f"{len(views)} of {len(stops)} stops show a turntable marker",
            )
        init[e] = _eye_initial_pose(views, intrinsics[e])
        for o in views:
            o.used = True

    sigma_angle = max(repeatability / 3.0, 1e-9)
    notes: list[str] = []
    for _ in range(3):  # fit, drop gross outlier views, refit
        used = [o for o in obs.values() if o.used]
        poses, corr, bias = _joint_fit(eyes, stops, used, intrinsics, init,
                                       fit_stop_angles=fit_stop_angles,
                                       sigma_angle=sigma_angle, sigma_px=0.3,
                                       fit_corner_bias=fit_corner_bias)
        dropped = False
        for o in used:
            T = poses[o.eye] @ rot_z(o.angle + corr[o.stop])
            r, t = rt_from_pose(T)
            rms = _rms(_shrink(_project(o.obj_pts, r, t, intrinsics[o.eye]), bias) - o.img_pts)
            if rms > outlier_px:
                o.used = False
                dropped = True
                notes.append(f"{o.eye} stop {o.stop}: rejected, {rms:.1f} px off the joint fit")
        init = poses
        if not dropped:
            break
    for e in eyes:
        n = sum(len(obs[(e, k)].ring_ids) for k in stops if obs[(e, k)].used)
        if n < min_markers_per_eye:
            raise TooFewDetections(f"eye {e!r}", n, min_markers_per_eye, "after outlier rejection")

    observed = {k: any(obs[(e, k)].used for e in eyes) for k in stops}
    if fit_stop_angles:
        corr = {k: (v if observed[k] else 0.0) for k, v in corr.items()}
    rms_view, rms_eye = {}, {}
    for e in eyes:
        allr = []
        for k in stops:
            o = obs[(e, k)]
            if not o.ring_ids:
                rms_view[(e, k)] = float("nan")
                continue
            r, t = rt_from_pose(poses[e] @ rot_z(o.angle + corr[k]))
            res = _shrink(_project(o.obj_pts, r, t, intrinsics[e]), bias) - o.img_pts
            rms_view[(e, k)] = _rms(res)
            if o.used:
                allr.append(res)
        rms_eye[e] = _rms(np.concatenate(allr))
    return ScanCalibration(layout, dict(intrinsics), {k: float(angles[k]) for k in stops},
                           poses, corr, observed, obs, rms_eye, rms_view, corner_bias_px=bias,
                           notes=notes)


# --------------------------------------------------------------------------------------
# Plant frame
# --------------------------------------------------------------------------------------


def _upright_marker_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """T_turntable_marker of an upright tag: marker y = turntable z, marker x at ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, 0] = [c, s, 0.0]
    T[:3, 1] = [0.0, 0.0, 1.0]
    T[:3, 2] = [s, -c, 0.0]  # x × y: face toward −y of the plant frame
    T[:3, 3] = [x, y, z]
    return T


def estimate_plant_frame(
    calib: ScanCalibration,
    *,
    pot_radius_at_marker: float,
    marker_height: float,
    marker: PlantMarker = POT_MARKER,
    outlier_px: float = 2.0,
    min_views: int = 2,
    fit_corner_bias: bool = True,
    min_views_bias: int = 12,
) -> PlantFrameEstimate:
    """T_turntable_plant from every view of the pot marker (stored on ``calib`` too).

    The tag stands upright on the pot's −y side; ``marker_height`` is its centre's height
    above the pot bottom and ``pot_radius_at_marker`` the horizontal distance from the pot
    axis to the tag's face (metres).  One 4-parameter fit (tag position and yaw on the plate)
    to the corners of all views, camera poses held at the scan calibration's.
    """
    if not (pot_radius_at_marker > 0 and marker_height >= 0):
        raise CalibrationError(
            f"pot_radius_at_marker must be > 0 and marker_height ≥ 0, got "
            f"{pot_radius_at_marker}, {marker_height}"
        )
    if marker.dictionary != calib.layout.dictionary:
        raise CalibrationError(
            f"pot marker dictionary {marker.dictionary} differs from the ring's "
            f"{calib.layout.dictionary}; detections were made with the ring's only"
        )
    local = marker_corners_local(marker.size)
    views = []
    for (eye, stop), o in sorted(calib.observations.items()):
        if marker.marker_id in o.markers:
            views.append((eye, stop, o.markers[marker.marker_id], calib.T_cam_turntable_at_stop(
                eye, stop)))
    if len(views) < min_views:
        raise TooFewDetections(f"pot marker id {marker.marker_id}", len(views), min_views)

    # initial guess: median of per-view IPPE poses mapped to the turntable frame
    guesses = []
    for eye, _stop, px, T_ct in views:
        K = calib.intrinsics[eye]
        ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            local, px, K.K, K.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            continue
        for rv, tv in zip(rvecs, tvecs, strict=True):
            T = np.linalg.inv(T_ct) @ pose_from_rt(rv, tv)
            up = T[:3, 1] @ [0.0, 0.0, 1.0]
            if up > 0.9:  # the upright solution of IPPE's two
                guesses.append([*T[:3, 3], np.arctan2(T[1, 0], T[0, 0])])
                break
    if not guesses:
        raise CalibrationError("no view of the pot marker gives an upright tag pose")
    g = np.array(guesses)
    yaw0 = np.arctan2(np.median(np.sin(g[:, 3])), np.median(np.cos(g[:, 3])))
    p = np.r_[np.median(g[:, :3], axis=0), yaw0]

    def view_res(p, v):
        eye, _stop, px, T_ct = v
        pts = _transform(T_ct @ _upright_marker_pose(*p[:4]), local)
        q = _project(pts, np.zeros(3), np.zeros(3), calib.intrinsics[eye])
        return (_shrink(q, p[4]) - px).ravel()

    # the corner bias: the ring fit's (many markers), refitted here only on many views
    p = np.r_[p, calib.corner_bias_px]
    n_p = 5 if (fit_corner_bias and len(views) >= min_views_bias) else 4
    active = list(views)
    for _round in range(3):
        for _ in range(20):
            r = np.concatenate([view_res(p, v) for v in active])
            J = np.zeros((len(r), n_p))
            for c in range(n_p):
                dp = np.zeros(5)
                dp[c] = 1e-7
                J[:, c] = (np.concatenate([view_res(p + dp, v) for v in active])
                           - np.concatenate([view_res(p - dp, v) for v in active])) / 2e-7
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            p[:n_p] = p[:n_p] + step
            if np.max(np.abs(step)) < 1e-10:
                break
        per_view = [_rms(view_res(p, v)) for v in active]
        med = float(np.median(per_view))
        keep = [v for v, e in zip(active, per_view, strict=True)
                if e <= max(outlier_px, 4 * med)]
        if len(keep) == len(active) or len(keep) < min_views:
            break
        active = keep
    rms = _rms(np.concatenate([view_res(p, v) for v in active]))
    T_tm = _upright_marker_pose(*p[:4])
    T_tp = np.eye(4)
    T_tp[:3, :3] = rot_z(p[3])[:3, :3]
    T_tp[:3, 3] = T_tm[:3, 3] + T_tp[:3, :3] @ [0.0, pot_radius_at_marker, -marker_height]
    est = PlantFrameEstimate(T_tp, T_tm, len(active), len(views) - len(active), rms,
                             float(p[4]))
    calib.T_turntable_plant = T_tp
    calib.plant = est
    return est


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(position error in metres, rotation error in degrees) between two poses."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), float(ang)
