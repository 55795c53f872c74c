"""Where the station's ArUco markers are: station configuration, as plain data.

Turntable frame: origin at the plate's top centre, z up (the rotation axis), metres; it turns
with the plate.  Marker frame (cv2.aruco's pose convention): origin at the marker centre,
x toward the printed image's right edge, y toward its *top* edge, z out of the printed face.
Corners are listed in cv2.aruco's order: top-left, top-right, bottom-right, bottom-left.

Turntable ring: marker k of ``count`` has id ``first_id + k`` and sits at angle
θ_k = 2πk/count (counter-clockwise from the turntable's +x, seen from above), its centre
``radius`` from the axis and ``lift`` above the top, face up (marker z = turntable z), marker
y pointing radially outward, so marker x = y × z points clockwise.

Plant marker: one tag glued upright on the pot (marker y = plant z, marker z = plant −y, marker
x = plant +x); where it sits on the pot (height, distance from the axis) is per-pot data the
caller passes to :func:`reconstruction.calibration.estimate_plant_frame`.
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
class PlantMarker:
    dictionary: str = "DICT_4X4_50"
    marker_id: int = 20
    size: float = 0.03  # m, black border side


TURNTABLE_RING = TurntableMarkerRing()
POT_MARKER = PlantMarker()
