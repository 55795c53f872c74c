"""OpenCV pinhole cameras for the ray caster: exact per-pixel rays through a distorted lens.

Convention (OpenCV): camera x right, y down, z forward; ``T_world_cam`` is the camera's pose in
the world.  Pixel ``(u, v)`` has its centre at integer coordinates, as ``cv2.projectPoints``
assumes, so a ray cast through pixel (u, v) projects back to exactly (u, v).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from drivers.interfaces import CameraIntrinsics

_RIGID_TOL = 1e-6


def _distort(x: np.ndarray, y: np.ndarray, dist) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's (k1 k2 p1 p2 k3) model on normalized coordinates."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def _undistort_exact(xd: np.ndarray, yd: np.ndarray, K: np.ndarray, dist) -> np.ndarray:
    """Normalized undistorted (x, y) for distorted normalized (xd, yd), to ~1e-12.

    cv2.undistortPoints (iterated to convergence) gives the start; a few vectorised Newton steps
    on the forward model make it exact even in strongly distorted corners.
    """
    pts = np.stack([xd * K[0, 0] + K[0, 2], yd * K[1, 1] + K[1, 2]], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    x, y = cv2.undistortPoints(pts, K, np.asarray(dist, float), criteria=crit).reshape(-1, 2).T
    k1, k2, p1, p2, k3 = dist
    for _ in range(4):
        ex, ey = _distort(x, y, dist)
        ex, ey = ex - xd, ey - yd
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d(radial)/d(r2)
        a = radial + 2 * g * x * x + 2 * p1 * y + 6 * p2 * x
        b = 2 * g * x * y + 2 * p1 * x + 2 * p2 * y
        d = radial + 2 * g * y * y + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        x = x - (d * ex - b * ey) / det
        y = y - (a * ey - b * ex) / det
    return np.stack([x, y], -1)


@functools.lru_cache(maxsize=16)
def _camera_rays(intr: CameraIntrinsics) -> np.ndarray:
    """Unit ray directions (H, W, 3) float32 in the camera frame, one per pixel centre."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64),
                       np.arange(intr.height, dtype=np.float64))
    xd = (u.ravel() - intr.cx) / intr.fx
    yd = (v.ravel() - intr.cy) / intr.fy
    if any(intr.dist):
        xy = _undistort_exact(xd, yd, intr.K, tuple(float(c) for c in intr.dist))
    else:
        xy = np.stack([xd, yd], -1)
    d = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = d.reshape(intr.height, intr.width, 3).astype(np.float32)
    rays.setflags(write=False)
    return rays


def validate_pose(T: np.ndarray, name: str = "T_world_cam") -> np.ndarray:
    """``T`` as a float64 4×4 rigid transform, or ValueError saying what is wrong with it."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be 4×4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} has non-finite entries")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=_RIGID_TOL):
        raise ValueError(f"{name} bottom row must be [0 0 0 1], got {T[3]}")
    R = T[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > _RIGID_TOL:
        raise ValueError(f"{name} rotation is not orthonormal (max |RᵀR − I| = {err:.3g})")
    if np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation has det −1: a reflection, not a rotation")
    return T


class PinholeCamera:
    """A posed OpenCV camera: per-pixel world rays for casting, ``project`` for checking."""

    def __init__(self, intrinsics: CameraIntrinsics, T_world_cam: np.ndarray):
        if not isinstance(intrinsics, CameraIntrinsics):
            raise TypeError("intrinsics must be a CameraIntrinsics")
        vals = [intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, *intrinsics.dist]
        if not np.all(np.isfinite(vals)):
            raise ValueError("camera intrinsics have non-finite entries")
        self.intrinsics = intrinsics
        self.T_world_cam = validate_pose(T_world_cam)
        self._world_rays: np.ndarray | None = None

    @property
    def width(self) -> int:
        return int(self.intrinsics.width)

    @property
    def height(self) -> int:
        return int(self.intrinsics.height)

    @property
    def center(self) -> np.ndarray:
        """The optical centre in the world frame."""
        return self.T_world_cam[:3, 3].copy()

    def camera_rays(self) -> np.ndarray:
        """Unit rays (H, W, 3) float32 in the camera frame (read-only, cached per intrinsics)."""
        try:
            return _camera_rays(self.intrinsics)
        except TypeError:  # unhashable intrinsics (e.g. dist given as a list): no cache
            return _camera_rays.__wrapped__(self.intrinsics)

    def pixel_rays(self) -> np.ndarray:
        """Unit rays (H, W, 3) float32 in the world frame, exact through the lens distortion."""
        if self._world_rays is None:
            R = self.T_world_cam[:3, :3].astype(np.float32)
            self._world_rays = np.ascontiguousarray(self.camera_rays() @ R.T)
        return self._world_rays

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """Points (N, 3) from the world into the camera frame."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        return (p - t) @ R

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of world points, with distortion (cv2.projectPoints).

        Points behind the camera are projected too (as OpenCV does); check ``to_camera`` z.
        """
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        T_cam_world = np.linalg.inv(self.T_world_cam)
        rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
        uv, _ = cv2.projectPoints(p, rvec, T_cam_world[:3, 3], self.intrinsics.K,
                                  self.intrinsics.dist_coeffs)
        return uv.reshape(-1, 2)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam of a camera at ``eye`` looking at ``target``, image up roughly along ``up``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    if np.linalg.norm(z) < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T
