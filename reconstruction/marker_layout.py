"""Where the station's ArUco markers are: station configuration, as plain data.

Turntable frame: origin at the plate's top centre, z up (the rotation axis), metres; it turns
with the plate.  Marker frame (cv2.aruco's pose convention): origin at the marker centre,
x toward the printed image's right edge, y toward its *top* edge, z out of the printed face.
Corners are listed in cv2.aruco's order: top-left, top-right, bottom-right, bottom-left.

Turntable ring: marker k of ``count`` has id ``first_id + k`` and sits at angle
θ_k = 2πk/count (counter-clockwise from the turntable's +x, seen from above), its centre
``radius`` from the axis and ``lift`` above the top, face up (marker z = turntable z), marker
y pointing radially outward, so marker x = y × z points clockwise.

Pot tags: ``count`` tags glued upright around the pot at equal angles (a printed band), tag k
(id ``first_id + k``) facing out along plant-frame yaw ``first_yaw + 2πk/count``: marker z =
that outward direction, marker y = plant z, marker x = y × z.  Tag ``first_id`` faces the plant
frame's −y, which is what fixes the plant frame's yaw.  How far the tags stand from the pot axis
and how high they sit depend on the pot; :func:`reconstruction.calibration.estimate_plant_frame`
fits both (or takes them from a recipe).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def marker_corners_local(size: float) -> np.ndarray:
    """The black border's corners (4, 3) in the marker frame, cv2.aruco order (TL TR BR BL)."""
    s = 0.5 * float(size)
    return np.array([[-s, s, 0.0], [s, s, 0.0], [s, -s, 0.0], [-s, -s, 0.0]])


@dataclass(frozen=True)
class TurntableMarkerRing:
    dictionary: str = "DICT_4X4_50"
    count: int = 8
    first_id: int = 0
    size: float = 0.055  # m, black border side
    radius: float = 0.16  # m, axis to marker centre
    lift: float = 0.0005  # m, marker face above the plate top

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self.first_id + k for k in range(self.count))

    def T_turntable_marker(self, marker_id: int) -> np.ndarray:
        k = int(marker_id) - self.first_id
        if not 0 <= k < self.count:
            raise KeyError(f"marker id {marker_id} is not on the turntable ring {self.ids}")
        th = 2.0 * np.pi * k / self.count
        y = np.array([np.cos(th), np.sin(th), 0.0])
        z = np.array([0.0, 0.0, 1.0])
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(y, z), y, z
        T[:3, 3] = self.radius * y + self.lift * z
        return T

    def corners_turntable(self, marker_id: int) -> np.ndarray:
        """The marker's corners (4, 3) in the turntable frame, cv2.aruco order."""
        T = self.T_turntable_marker(marker_id)
        return marker_corners_local(self.size) @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class PotTags:
    dictionary: str = "DICT_4X4_50"
    first_id: int = 20
    count: int = 4
    size: float = 0.04  # m, black border side
    first_yaw: float = -0.5 * np.pi  # rad, plant-frame direction tag first_id faces

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self.first_id + k for k in range(self.count))

    def yaw(self, marker_id: int) -> float:
        """Plant-frame direction (rad about z) that tag ``marker_id`` faces."""
        k = int(marker_id) - self.first_id
        if not 0 <= k < self.count:
            raise KeyError(f"marker id {marker_id} is not a pot tag {self.ids}")
        return self.first_yaw + 2.0 * np.pi * k / self.count

    def T_plant_tag(self, marker_id: int, distance: float, height: float) -> np.ndarray:
        """Tag pose in the plant frame, its centre ``distance`` from the pot axis and
        ``height`` above the pot bottom (metres)."""
        a = self.yaw(marker_id)
        out = np.array([np.cos(a), np.sin(a), 0.0])
        up = np.array([0.0, 0.0, 1.0])
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(up, out), up, out
        T[:3, 3] = distance * out + height * up
        return T


TURNTABLE_RING = TurntableMarkerRing()
POT_TAGS = PotTags()
