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
A stereo camera's right eye can be tied to its left by the factory extrinsics, so the pair
shares one pose (an eye that sees no marker at all then still gets one).

The plant frame W (origin at the pot's bottom centre, z up = turntable z, the first pot tag
facing W's −y) is fitted in the turntable frame from every detection of the tags around the
pot, with the camera poses above held fixed: :func:`estimate_plant_frame`.

Frames: T_a_b maps points from frame b into frame a (4×4, metres); OpenCV camera frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drivers.interfaces import CameraIntrinsics, Frame
from reconstruction.marker_layout import (
    POT_TAGS,
    TURNTABLE_RING,
    PotTags,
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
    """Projected marker corners (4 per marker) moved as if each border edge lay ``b`` px
    inside: the inward bias of cv2.aruco's refined corners, which otherwise tilts poses.

    Each corner moves by the d with d·n = b for the inward normals n of both its edges, so a
    foreshortened (sheared) quad's corners move along the right direction, not to its centre.
    """
    if b == 0.0:
        return q
    q4 = q.reshape(-1, 4, 2)
    e = np.roll(q4, -1, axis=1) - q4  # edge i: corner i → i+1
    e /= np.maximum(np.linalg.norm(e, axis=2, keepdims=True), 1e-9)
    n = np.stack([-e[..., 1], e[..., 0]], axis=2)  # a normal to each edge ...
    c = q4.mean(axis=1, keepdims=True)
    mid = 0.5 * (q4 + np.roll(q4, -1, axis=1))
    n *= np.sign(np.sum((c - mid) * n, axis=2, keepdims=True))  # ... pointing inward
    n_in, n_out = n, np.roll(n, 1, axis=1)  # corner i: edges i (leaving) and i−1 (arriving)
    A = np.stack([n_in, n_out], axis=2)  # (M, 4, 2, 2)
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    ok = np.abs(det) > 1e-6
    det = np.where(ok, det, 1.0)
    dx = b * (A[..., 1, 1] - A[..., 0, 1]) / det  # Cramer on A d = (b, b)
    dy = b * (A[..., 0, 0] - A[..., 1, 0]) / det
    d = np.where(ok[..., None], np.stack([dx, dy], axis=2), 0.0)
    return (q4 + d).reshape(-1, 2)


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


DEFAULT_CORNER_REFINEMENT = "SUBPIX"
CORNER_REFINEMENTS = ("NONE", "SUBPIX", "CONTOUR", "APRILTAG")


def make_detector(dictionary: str,
                  corner_refinement: str = DEFAULT_CORNER_REFINEMENT) -> cv2.aruco.ArucoDetector:
    """cv2.aruco detector; ``corner_refinement`` one of CORNER_REFINEMENTS.

    SUBPIX by default: on the 20–30 px markers of the simulated lightbox, CONTOUR's corners
    scatter less but carry a ~1 px inward bias that the edge-shift model of :func:`_shrink`
    does not fully capture for the steep upper eyes (0.2–0.3° error there at 4 or 8 stops,
    against ≤ 0.06° with SUBPIX, whose ~0.3 px bias the fits estimate and remove).
    """
    if corner_refinement not in CORNER_REFINEMENTS:
        raise CalibrationError(f"corner_refinement must be one of {CORNER_REFINEMENTS}, got "
                               f"{corner_refinement!r}")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, f"CORNER_REFINE_{corner_refinement}")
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
    stereo_pairs: dict = field(default_factory=dict)  # right eye → left eye it was tied to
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
    tag_distance: float  # m, tag centre to pot axis (fitted or given)
    tag_height: float  # m, tag centre above the pot bottom (fitted or given)
    tag_ids_seen: list[int]
    detections_used: int  # tag detections (one tag in one view) in the fit
    detections_rejected: int
    rms_px: float
    corner_bias_px: float = 0.0  # inward shift of detected corners (the ring fit's or refitted)
    fitted: list[str] = field(default_factory=list)  # which parameters were fitted
    # formal 1σ from the fit (corner noise taken as independent, so somewhat optimistic)
    yaw_sigma_deg: float = float("nan")
    xy_sigma_m: float = float("nan")

    def summary(self) -> dict:
        return {
            "T_turntable_plant": np.round(self.T_turntable_plant, 7).tolist(),
            "tag_distance_m": round(self.tag_distance, 6),
            "tag_height_m": round(self.tag_height, 6),
            "tag_ids_seen": self.tag_ids_seen,
            "detections_used": self.detections_used,
            "detections_rejected": self.detections_rejected,
            "rms_px": round(self.rms_px, 4),
            "fitted": self.fitted,
            "yaw_sigma_deg": round(self.yaw_sigma_deg, 5),
            "xy_sigma_m": round(self.xy_sigma_m, 7),
        }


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
    fit_corner_bias: bool, rigs: dict | None = None, iterations: int = 30,
):
    """LM over per-eye poses (6 each) and per-stop angle errors (1 each, Gaussian prior).

    ``rigs``: eye → (parent eye, T_eye_parent): that eye is not free but rigidly tied to its
    parent (a stereo pair's right eye to its left by the factory extrinsics).
    """
    rigs = rigs or {}
    free = [e for e in eyes if e not in rigs]
    ei = {e: i for i, e in enumerate(free)}
    root = {e: rigs[e][0] if e in rigs else e for e in eyes}
    A = {e: rigs[e][1] if e in rigs else np.eye(4) for e in eyes}
    si = {k: i for i, k in enumerate(stops)}
    n_e = 6 * len(free)
    n_s = n_e + (len(stops) if fit_stop_angles else 0)
    n_p = n_s + 1  # last: the detector's inward corner bias, px, shared by all views
    p = np.zeros(n_p)
    for e in free:
        r, t = rt_from_pose(init[e])
        p[6 * ei[e]: 6 * ei[e] + 6] = np.r_[r, t]

    def eye_pose(e: str, pr: np.ndarray) -> np.ndarray:
        return A[e] @ pose_from_rt(pr[:3], pr[3:])

    def block(o: ViewObservation, pr: np.ndarray, d: float, b: float) -> np.ndarray:
        r, t = rt_from_pose(eye_pose(o.eye, pr) @ rot_z(o.angle + d))
        q = _shrink(_project(o.obj_pts, r, t, intrinsics[o.eye]), b)
        return (q - o.img_pts).ravel()

    def params(p, o):
        j0 = 6 * ei[root[o.eye]]
        return j0, p[j0: j0 + 6]

    def residuals(p):
        rs = []
        for o in used:
            d = p[n_e + si[o.stop]] if fit_stop_angles else 0.0
            rs.append(block(o, params(p, o)[1], d, p[-1]))
        if fit_stop_angles:
            rs.append(p[n_e:n_s] / sigma_angle * sigma_px)
        return np.concatenate(rs)

    def jacobian(p):
        rows = []
        h = 1e-6
        for o in used:
            j0, pe = params(p, o)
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
        H, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(10):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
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
    poses = {e: eye_pose(e, p[6 * ei[root[e]]: 6 * ei[root[e]] + 6]) for e in eyes}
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
    stereo_pairs: list[tuple[str, str, np.ndarray]] | None = None,
    corner_refinement: str = DEFAULT_CORNER_REFINEMENT,
) -> ScanCalibration:
    """Fit every eye's static pose to the plate from all its ring detections at all stops.

    ``frames_by_stop``: stop index → the frames every eye took there; ``angles``: stop → the
    commanded (encoder) plate angle in radians; ``intrinsics``: eye name → its lens (the
    device's, used for undistortion).  An eye with fewer than ``min_markers_per_eye`` ring
    marker detections over the whole scan raises :class:`TooFewDetections`.  With
    ``fit_stop_angles`` each stop also gets a landing-error δ_k (prior σ = repeatability/3).

    ``stereo_pairs``: (left eye, right eye, T_left_right) of each stereo camera (its factory
    extrinsics): the right eye is then fitted as the left one's rigid partner, so both eyes'
    markers pin one pose.  A single eye seen at a steep angle leaves its rotation about the
    image's vertical and its sideways shift poorly separated; the pair's wider view of the
    ring separates them.
    """
    if not frames_by_stop:
        raise CalibrationError("no frames given")
    detector = make_detector(layout.dictionary, corner_refinement)
    obs = _observe(frames_by_stop, angles, intrinsics, layout, detector)
    eyes = sorted({e for e, _ in obs})
    stops = sorted(frames_by_stop)
    for e in eyes:
        missing = [k for k in stops if (e, k) not in obs]
        if missing:
            raise CalibrationError(f"eye {e!r} has no frame at stop(s) {missing}")
    for o in obs.values():
        _single_view_pnp(o, intrinsics[o.eye])

    rigs = _rigs(stereo_pairs, eyes)
    init = {}
    for e in eyes:
        views = [obs[(e, k)] for k in stops if obs[(e, k)].ring_ids]
        for o in views:
            o.used = True
        if e in rigs:
            continue
        group = [e] + [r for r, (parent, _) in rigs.items() if parent == e]
        n = sum(len(obs[(g, k)].ring_ids) for g in group for k in stops)
        if n < min_markers_per_eye:
            raise TooFewDetections(
                f"eye {e!r}" + (f" with its stereo partner {group[1]!r}" if len(group) > 1
                                else ""), n, min_markers_per_eye,
                f"{len(views)} of {len(stops)} stops show a turntable marker",
            )
        if views:
            init[e] = _eye_initial_pose(views, intrinsics[e])
        else:  # only the partner saw the ring
            r = group[1]
            init[e] = np.linalg.inv(rigs[r][1]) @ _eye_initial_pose(
                [obs[(r, k)] for k in stops if obs[(r, k)].ring_ids], intrinsics[r])

    sigma_angle = max(repeatability / 3.0, 1e-9)
    notes: list[str] = []
    for _ in range(3):  # fit, drop gross outlier views, refit
        used = [o for o in obs.values() if o.used]
        poses, corr, bias = _joint_fit(eyes, stops, used, intrinsics, init,
                                       fit_stop_angles=fit_stop_angles,
                                       sigma_angle=sigma_angle, sigma_px=0.3,
                                       fit_corner_bias=fit_corner_bias, rigs=rigs)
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
        if e in rigs:
            continue
        group = [e] + [r for r, (parent, _) in rigs.items() if parent == e]
        n = sum(len(obs[(g, k)].ring_ids) for g in group for k in stops if obs[(g, k)].used)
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
        rms_eye[e] = _rms(np.concatenate(allr)) if allr else float("nan")
    return ScanCalibration(layout, dict(intrinsics), {k: float(angles[k]) for k in stops},
                           poses, corr, observed, obs, rms_eye, rms_view, corner_bias_px=bias,
                           notes=notes, stereo_pairs={r: p for r, (p, _) in rigs.items()})


def _rigs(stereo_pairs, eyes: list[str]) -> dict:
    """right eye → (left eye, T_right_left) for every stereo pair whose eyes both took frames."""
    rigs = {}
    for left, right, T_left_right in stereo_pairs or []:
        if left not in eyes or right not in eyes:
            missing = [e for e in (left, right) if e not in eyes]
            raise CalibrationError(f"stereo pair ({left}, {right}): no frames from {missing}")
        if right in rigs or left in rigs or any(p == right for p, _ in rigs.values()):
            raise CalibrationError(f"stereo pair ({left}, {right}): an eye is in two pairs")
        T = np.asarray(T_left_right, np.float64)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6):
            raise CalibrationError(f"stereo pair ({left}, {right}): T_left_right is not rigid")
        rigs[right] = (left, np.linalg.inv(T))
    return rigs


# --------------------------------------------------------------------------------------
# Plant frame
# --------------------------------------------------------------------------------------


def _plant_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """T_turntable_plant of an upright pot: z along the plate's axis, ``yaw`` about it."""
    T = rot_z(yaw)
    T[:3, 3] = [x, y, z]
    return T


@dataclass
class _TagView:
    eye: str
    stop: int
    tag_id: int
    px: np.ndarray  # (4, 2) detected corners
    T_cam_turntable: np.ndarray


def _tag_views(calib: ScanCalibration, tags: PotTags) -> list[_TagView]:
    out = []
    for (eye, stop), o in sorted(calib.observations.items()):
        for tid in tags.ids:
            if tid in o.markers:
                out.append(_TagView(eye, stop, tid, o.markers[tid],
                                    calib.T_cam_turntable_at_stop(eye, stop)))
    return out


def _initial_plant_guess(calib, tags: PotTags, views: list[_TagView], local: np.ndarray,
                         distance: float | None):
    """(x, y, yaw, distance, tag centre height) from per-detection IPPE tag poses."""
    rows = []  # per detection: tag centre (3,), plant yaw implied by the tag's x axis, tag yaw
    for v in views:
        K = calib.intrinsics[v.eye]
        ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            local, v.px, K.K, K.dist_coeffs, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:
            continue
        for rv, tv in zip(rvecs, tvecs, strict=True):
            T = np.linalg.inv(v.T_cam_turntable) @ pose_from_rt(rv, tv)
            if T[2, 1] > 0.9:  # the upright solution of IPPE's two
                a = tags.yaw(v.tag_id)
                yaw = np.arctan2(T[1, 0], T[0, 0]) - a - 0.5 * np.pi
                rows.append((T[:3, 3], yaw, a))
                break
    if not rows:
        raise CalibrationError("no view of a pot tag gives an upright tag pose")
    yaws = np.array([r[1] for r in rows])
    yaw0 = float(np.arctan2(np.median(np.sin(yaws)), np.median(np.cos(yaws))))
    c = np.array([r[0] for r in rows])
    u = np.array([[np.cos(yaw0 + r[2]), np.sin(yaw0 + r[2])] for r in rows])
    if distance is None:  # centre_i = p + d·u_i, linear in (px, py, d)
        A = np.zeros((2 * len(rows), 3))
        A[0::2, 0], A[1::2, 1] = 1.0, 1.0
        A[:, 2] = u.ravel()
        sol = np.linalg.lstsq(A, c[:, :2].ravel(), rcond=None)[0]
        xy, d = sol[:2], float(sol[2])
    else:
        d = float(distance)
        xy = np.median(c[:, :2] - d * u, axis=0)
    return float(xy[0]), float(xy[1]), yaw0, d, float(np.median(c[:, 2]))


def estimate_plant_frame(
    calib: ScanCalibration,
    *,
    tags: PotTags = POT_TAGS,
    tag_distance: float | None = None,
    tag_height: float | None = None,
    outlier_px: float = 2.0,
    min_detections: int = 2,
    fit_corner_bias: bool = True,
    min_detections_bias: int = 12,
) -> PlantFrameEstimate:
    """T_turntable_plant from every detection of every pot tag (stored on ``calib`` too).

    The plant frame W has its z along the plate's axis (an upright pot), its origin on the pot
    axis at the pot bottom and its −y where tag ``tags.first_id`` faces.  One least-squares fit
    over the corners of all tag detections, camera poses held at the scan calibration's:
    the pot's position and yaw on the plate, plus ``tag_distance`` (tag centre to pot axis,
    m) and ``tag_height`` (tag centre above the pot bottom, m) unless given (from a recipe).
    The distance can only be fitted when two or more different tags were seen.  Without
    ``tag_height`` the pot bottom is taken to stand on the plate (W's origin at plate height);
    with it, the pot bottom's height is fitted instead (a saucer, a riser).
    """
    for name, val in (("tag_distance", tag_distance), ("tag_height", tag_height)):
        if val is not None and not (np.isfinite(val) and val >= 0):
            raise CalibrationError(f"{name} must be a finite length ≥ 0, got {val}")
    if tags.dictionary != calib.layout.dictionary:
        raise CalibrationError(
            f"pot tag dictionary {tags.dictionary} differs from the ring's "
            f"{calib.layout.dictionary}; detections were made with the ring's only"
        )
    local = marker_corners_local(tags.size)
    views = _tag_views(calib, tags)
    if len(views) < min_detections:
        raise TooFewDetections(f"pot tags {list(tags.ids)}", len(views), min_detections)
    seen = sorted({v.tag_id for v in views})
    if tag_distance is None and len(seen) < 2:
        raise CalibrationError(
            f"only pot tag {seen[0]} was seen: the tags' distance from the pot axis cannot be "
            f"fitted from one tag; give tag_distance (from the recipe)"
        )
    x0, y0, yaw0, d0, c0 = _initial_plant_guess(calib, tags, views, local, tag_distance)
    # parameters: x, y, yaw, distance, height (tag centre above pot bottom), pot-bottom z, bias
    p = np.array([x0, y0, yaw0, d0, c0 if tag_height is None else float(tag_height),
                  0.0 if tag_height is None else c0 - float(tag_height), calib.corner_bias_px])
    active = [0, 1, 2]
    if tag_distance is None:
        active.append(3)
    active.append(4 if tag_height is None else 5)
    if fit_corner_bias and len(views) >= min_detections_bias:
        active.append(6)

    def view_res(p, v: _TagView):
        T_tag = _plant_pose(p[0], p[1], p[5], p[2]) @ tags.T_plant_tag(v.tag_id, p[3], p[4])
        pts = _transform(v.T_cam_turntable @ T_tag, local)
        q = _project(pts, np.zeros(3), np.zeros(3), calib.intrinsics[v.eye])
        return (_shrink(q, p[6]) - v.px).ravel()

    def all_res(p, vs):
        return np.concatenate([view_res(p, v) for v in vs])

    def jacobian(p, vs, n_res):
        """Central differences of the residuals over the active parameters."""
        J = np.zeros((n_res, len(active)))
        for c, a in enumerate(active):
            dp = np.zeros(len(p))
            dp[a] = 1e-7
            J[:, c] = (all_res(p + dp, vs) - all_res(p - dp, vs)) / 2e-7
        return J

    used = list(views)
    for _round in range(3):
        for _ in range(30):
            r = all_res(p, used)
            J = jacobian(p, used, len(r))
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            p[active] += step
            if np.max(np.abs(step)) < 1e-10:
                break
        per_view = [_rms(view_res(p, v)) for v in used]
        med = float(np.median(per_view))
        keep = [v for v, e in zip(used, per_view, strict=True)
                if e <= max(outlier_px, 4 * med)]
        if len(keep) == len(used) or len(keep) < min_detections:
            break
        used = keep
    r = all_res(p, used)
    J = jacobian(p, used, len(r))
    dof = max(len(r) - len(active), 1)
    cov = (r @ r / dof) * np.linalg.pinv(J.T @ J)
    T_tp = _plant_pose(p[0], p[1], p[5], p[2])
    est = PlantFrameEstimate(
        T_turntable_plant=T_tp,
        tag_distance=float(p[3]),
        tag_height=float(p[4]),
        tag_ids_seen=seen,
        detections_used=len(used),
        detections_rejected=len(views) - len(used),
        rms_px=_rms(all_res(p, used)),
        corner_bias_px=float(p[6]),
        fitted=[("x", "y", "yaw", "tag_distance", "tag_height", "pot_bottom_z",
                 "corner_bias")[a] for a in active],
        yaw_sigma_deg=float(np.degrees(np.sqrt(cov[2, 2]))),
        xy_sigma_m=float(np.sqrt(cov[0, 0] + cov[1, 1])),
    )
    calib.T_turntable_plant = T_tp
    calib.plant = est
    return est


def calibrate_scan_dir(views_dir, out_dir, **kwargs):
    """A scan folder's calibration → ``out_dir/calibration.json``; see
    :func:`reconstruction.capture.calibrate_scan_dir` (the scan-folder I/O lives there)."""
    from reconstruction.capture import calibrate_scan_dir as run

    return run(views_dir, out_dir, **kwargs)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(position error in metres, rotation error in degrees) between two poses."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), float(ang)
