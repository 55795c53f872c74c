"""ArUco markers as textured quads, and where their corners truly are.

Marker frame (OpenCV's ArUco pose convention, what ``solvePnP(..., SOLVEPNP_IPPE_SQUARE)``
and ``estimatePoseSingleMarkers`` use): origin at the marker centre, z out of the printed
face, x toward the image's right edge, y toward the image's *top* edge.  So image columns run
along +x and image rows along −y; (image y along +y with z out of the face would print the
marker mirrored, which no detector reads).  ``spec.size`` is the black border's side; the quad
is one module larger on every side, a white quiet zone, as a printed marker has.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from sim.plants.model import MarkerSpec, Material, Mesh
from sim.render.camera import validate_pose

TEXELS_PER_MODULE = 16  # a 4×4 marker is 8 modules with its quiet zone: 128 texels across
PAPER = (0.88, 0.88, 0.88)  # linear albedo of the white print


def aruco_dictionary(name: str):
    """The cv2.aruco predefined dictionary called ``name`` (e.g. "DICT_4X4_50")."""
    code = getattr(cv2.aruco, str(name), None)
    if not str(name).startswith("DICT_") or not isinstance(code, int):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(code)


def _modules(dictionary) -> int:
    return int(dictionary.markerSize) + 2  # data bits plus the one-module black border


@functools.lru_cache(maxsize=256)
def marker_texture(dictionary: str, marker_id: int,
                   texels_per_module: int = TEXELS_PER_MODULE) -> np.ndarray:
    """The marker image with a one-module white quiet zone, uint8 grey (read-only)."""
    d = aruco_dictionary(dictionary)
    if not 0 <= int(marker_id) < len(d.bytesList):
        raise ValueError(f"marker id {marker_id} not in {dictionary} (0..{len(d.bytesList) - 1})")
    n = _modules(d)
    img = cv2.aruco.generateImageMarker(d, int(marker_id), n * texels_per_module, borderBits=1)
    img = cv2.copyMakeBorder(img, *[texels_per_module] * 4, cv2.BORDER_CONSTANT, value=255)
    img.setflags(write=False)
    return img


def _T_world_marker(spec: MarkerSpec, T_world_parent) -> np.ndarray:
    return validate_pose(T_world_parent, "T_world_parent") @ validate_pose(
        spec.T_parent_marker, "T_parent_marker")


def _to_world(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def marker_part(spec: MarkerSpec, T_world_parent: np.ndarray,
                component_id: int) -> tuple[Mesh, Material]:
    """A two-triangle quad carrying the marker print, front (CCW) face toward +z of the marker.

    ``component_id`` only seeds the material; the caller pairs it with the mesh in its
    ``(mesh, id, material)`` parts list.
    """
    if not spec.size > 0:
        raise ValueError(f"marker size must be positive, got {spec.size}")
    d = aruco_dictionary(spec.dictionary)
    n = _modules(d)
    h = 0.5 * spec.size * (n + 2) / n
    # BL, BR, TR, TL in the marker frame; uv: u along image columns, v down the rows
    v = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    mesh = Mesh(_to_world(_T_world_marker(spec, T_world_parent), v), faces, uv)
    mat = Material(kind="texture", color=PAPER, texture=marker_texture(spec.dictionary,
                                                                       spec.marker_id),
                   noise=0.0, specular=0.03, pattern_seed=int(component_id))
    return mesh, mat


def marker_scene_part(spec: MarkerSpec, T_world_parent: np.ndarray,
                      component_id: int) -> tuple[Mesh, int, Material]:
    """``marker_part`` as a ready ``(mesh, component_id, material)`` entry for RayScene."""
    mesh, mat = marker_part(spec, T_world_parent, component_id)
    return mesh, int(component_id), mat


def marker_corners_local(spec: MarkerSpec) -> np.ndarray:
    """The black border's corners (4, 3) in the marker frame, cv2.aruco order (TL TR BR BL)."""
    s = 0.5 * spec.size
    return np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])


def marker_corners_world(spec: MarkerSpec, T_world_parent: np.ndarray) -> np.ndarray:
    """The black border's corners (4, 3) in the world, in cv2.aruco's order:
    top-left, top-right, bottom-right, bottom-left of the printed image."""
    return _to_world(_T_world_marker(spec, T_world_parent), marker_corners_local(spec))
