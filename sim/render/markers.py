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

from sim.plants.model import MarkerGroup, MarkerSpec, Material, Mesh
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


def _quad_local(spec: MarkerSpec) -> np.ndarray:
    """The printed quad's corners BL, BR, TR, TL in the marker frame (quiet zone included)."""
    if not spec.size > 0:
        raise ValueError(f"marker size must be positive, got {spec.size}")
    n = _modules(aruco_dictionary(spec.dictionary))
    h = 0.5 * spec.size * (n + 2) / n
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


def _specs(marker) -> list[MarkerSpec]:
    return [marker] if isinstance(marker, MarkerSpec) else list(marker)


def marker_part(marker: MarkerSpec | MarkerGroup, T_world_parent: np.ndarray,
                component_id: int) -> tuple[Mesh, Material]:
    """Two-triangle quads carrying the marker prints, front (CCW) faces toward +z of each marker.

    A :class:`MarkerGroup` (the tags around a pot) becomes one mesh whose texture is a square
    atlas of the tags' prints (square, so the renderer's mip choice sees the same texel size
    as for one tag).  ``component_id`` only seeds the material; the caller pairs it with the
    mesh in its ``(mesh, id, material)`` parts list.
    """
    specs = _specs(marker)
    if not specs:
        raise ValueError("a marker group needs at least one marker")
    if len({(s.dictionary, s.marker_id) for s in specs}) != len(specs):
        raise ValueError(f"duplicate marker ids in {[s.marker_id for s in specs]}")
    g = int(np.ceil(np.sqrt(len(specs))))  # atlas: g × g tiles
    verts, uvs, faces = [], [], []
    tiles = []
    for k, spec in enumerate(specs):
        tex = marker_texture(spec.dictionary, spec.marker_id)
        if tiles and tex.shape != tiles[0].shape:
            raise ValueError("markers in one group must share a dictionary's print size")
        tiles.append(tex)
        r, c = divmod(k, g)
        u0, v0 = c / g, r / g
        verts.append(_to_world(_T_world_marker(spec, T_world_parent), _quad_local(spec)))
        uvs.append(np.array([[u0, v0 + 1 / g], [u0 + 1 / g, v0 + 1 / g], [u0 + 1 / g, v0],
                             [u0, v0]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k)
    if g == 1:
        atlas = tiles[0]
    else:
        t = tiles[0].shape[0]
        atlas = np.full((g * t, g * t), 255, np.uint8)
        for k, tex in enumerate(tiles):
            r, c = divmod(k, g)
            atlas[r * t:(r + 1) * t, c * t:(c + 1) * t] = tex
        atlas.setflags(write=False)
    mesh = Mesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs))
    mat = Material(kind="texture", color=PAPER, texture=atlas, noise=0.0, specular=0.03,
                   pattern_seed=int(component_id))
    return mesh, mat


def marker_scene_part(marker: MarkerSpec | MarkerGroup, T_world_parent: np.ndarray,
                      component_id: int) -> tuple[Mesh, int, Material]:
    """``marker_part`` as a ready ``(mesh, component_id, material)`` entry for RayScene."""
    mesh, mat = marker_part(marker, T_world_parent, component_id)
    return mesh, int(component_id), mat


def marker_corners_local(spec: MarkerSpec) -> np.ndarray:
    """The black border's corners (4, 3) in the marker frame, cv2.aruco order (TL TR BR BL)."""
    s = 0.5 * spec.size
    return np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])


def marker_corners_world(spec: MarkerSpec, T_world_parent: np.ndarray) -> np.ndarray:
    """The black border's corners (4, 3) in the world, in cv2.aruco's order:
    top-left, top-right, bottom-right, bottom-left of the printed image."""
    return _to_world(_T_world_marker(spec, T_world_parent), marker_corners_local(spec))


# ---- ChArUco calibration boards -----------------------------------------------------------


@functools.lru_cache(maxsize=16)
def charuco_texture(squares_x: int, squares_y: int, square: float, marker: float,
                    dictionary: str, texels_per_square: int = 48) -> tuple[np.ndarray, float]:
    """(square texture, its side in metres): the printed board centred on white paper with one
    square of margin.  Square so the renderer's mip choice sees equal texel sizes both ways."""
    board = cv2.aruco.CharucoBoard((int(squares_x), int(squares_y)), float(square),
                                   float(marker), aruco_dictionary(dictionary))
    t = int(texels_per_square)
    img = board.generateImage((squares_x * t, squares_y * t), marginSize=0, borderBits=1)
    side_sq = max(squares_x, squares_y) + 2
    tex = np.full((side_sq * t, side_sq * t), 255, np.uint8)
    x0, y0 = (side_sq - squares_x) * t // 2, (side_sq - squares_y) * t // 2
    tex[y0:y0 + squares_y * t, x0:x0 + squares_x * t] = img
    tex.setflags(write=False)
    return tex, side_sq * square


def charuco_part(squares_x: int, squares_y: int, square: float, marker: float,
                 dictionary: str, T_world_board: np.ndarray,
                 component_id: int) -> tuple[Mesh, int, Material]:
    """A printed ChArUco board as one textured quad for RayScene.

    Board frame = cv2.aruco's ChArUco object frame: origin at the chessboard's top-left
    corner, x along the printed columns, y down the rows, z into the print; the printed face
    looks toward −z.
    """
    tex, side = charuco_texture(squares_x, squares_y, square, marker, dictionary)
    t_sq = tex.shape[0] / (side / square)  # texels per square
    x0 = -((tex.shape[1] - squares_x * t_sq) // 2) / t_sq * square
    y0 = -((tex.shape[0] - squares_y * t_sq) // 2) / t_sq * square
    v = np.array([[x0, y0, 0.0], [x0 + side, y0, 0.0], [x0 + side, y0 + side, 0.0],
                  [x0, y0 + side, 0.0]])  # TL TR BR BL of the paper
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 3, 2], [0, 2, 1]])  # normals toward −z: the printed side
    T = validate_pose(T_world_board, "T_world_board")
    mesh = Mesh(_to_world(T, v), faces, uv)
    mat = Material(kind="texture", color=PAPER, texture=tex, noise=0.0, specular=0.03,
                   pattern_seed=int(component_id))
    return mesh, int(component_id), mat
