"""Scores against simulator ground truth (evaluation only: never imported by the controller).

Today: which turntable markers a view really shows (so a detector can be scored on the
markers it had a fair chance to see), and how many of those cv2.aruco finds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim import ids
from sim.render.camera import PinholeCamera
from sim.render.markers import marker_corners_world

MIN_MARKER_PIXELS = 150.0  # black-border area below this is too small for any detector
MIN_FACING = 0.25  # cos of the angle between the marker normal and the line of sight
MIN_UNOCCLUDED = 0.95  # fraction of the marker's black-border square seen unoccluded


@dataclass
class MarkerVisibility:
    marker_id: int
    visible: bool
    pixels: float  # projected black-border area
    facing: float
    unoccluded: float


def marker_visibility(
    spec, index: int, T_world_parent: np.ndarray, camera: PinholeCamera, id_image: np.ndarray
) -> MarkerVisibility:
    """Is turntable marker ``index`` fully in view, big enough, facing and unoccluded?"""
    corners = marker_corners_world(spec, T_world_parent)
    centre = corners.mean(axis=0)
    normal = np.cross(corners[3] - corners[0], corners[1] - corners[0])  # TL→BL × TL→TR = +z
    normal /= np.linalg.norm(normal)
    to_cam = camera.T_world_cam[:3, 3] - centre
    facing = float(normal @ to_cam / np.linalg.norm(to_cam))
    T_cam_world = np.linalg.inv(camera.T_world_cam)
    z = corners @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    h, w = id_image.shape
    if facing <= 0 or np.any(z[:, 2] <= 0.01):
        return MarkerVisibility(spec.marker_id, False, 0.0, facing, 0.0)
    px = camera.project(corners).astype(np.float32)
    inside = np.all((px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h))
    area = float(abs(cv2.contourArea(px)))
    poly = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(poly, np.round(px).astype(np.int32), 1)
    covered = poly.astype(bool)
    n = max(int(covered.sum()), 1)
    unocc = float((id_image[covered] == ids.TURNTABLE_MARKER_BASE + index).sum()) / n
    visible = bool(
        inside and area >= MIN_MARKER_PIXELS and facing >= MIN_FACING and unocc >= MIN_UNOCCLUDED
    )
    return MarkerVisibility(spec.marker_id, visible, area, facing, unocc)


def detect_markers(image_rgb: np.ndarray, dictionary: str = "DICT_4X4_50") -> dict[int, np.ndarray]:
    """cv2.aruco detections in one image: marker id → its 4 corners (pixels)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(d, params)
    gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    corners, found, _ = detector.detectMarkers(gray)
    if found is None:
        return {}
    return {int(i): c.reshape(4, 2) for i, c in zip(found.ravel(), corners, strict=True)}
