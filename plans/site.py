"""The inspection site as obstacles: where the arm stands and what it could hit.

Why two files: the station file says where the arm base and the inspection turntable are (the
station needs those anyway); ``config/inspection_site.yaml`` adds what only the planner needs —
the bench, the turntable's disc, the camera and its stand, the lightbox — with the clearance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from drivers.config_files import config_path
from plans.collision_world import Obstacle, box_obstacle, cylinder_obstacle
from plans.errors import ModelError


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@dataclass
class InspectionSite:
    T_world_base: np.ndarray  # yumi_base_link in the world
    turntable_position: np.ndarray  # plate top centre, world
    obstacles: list[Obstacle]
    clearance: float
    self_clearance: float
    speed_scale: float
    acceleration: np.ndarray | None  # rad/s², URDF order, from the station file
    workspace: tuple[np.ndarray, np.ndarray] | None = None  # world box for every capsule end

    def T_world_turntable(self, angle: float) -> np.ndarray:
        T = rot_z(angle)
        T[:3, 3] = self.turntable_position
        return T


def _num(d: dict, key: str, where: str, n: int | None = None):
    if not isinstance(d, dict) or key not in d:
        raise ModelError(f"{where}: missing field {key!r}")
    try:
        a = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelError(f"{where}.{key}: expected numbers, got {d[key]!r}") from None
    if (n is None and a.ndim != 0) or (n is not None and a.shape != (n,)):
        raise ModelError(f"{where}.{key}: expected {n or 1} number(s), got {d[key]!r}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{where}.{key}: must be finite")
    return a if n is not None else float(a)


def load_inspection_site(station_cfg: dict, site_file: Path | str | None = None) -> InspectionSite:
    """The arm base, the turntable and the site's obstacles (world frame)."""
    p = Path(site_file) if site_file is not None else config_path("inspection_site.yaml")
    site = yaml.safe_load(p.read_text()) or {}
    w = str(p)
    insp = station_cfg.get("inspection") if isinstance(station_cfg, dict) else None
    if not isinstance(insp, dict):
        raise ModelError("station file: missing section 'inspection'")
    arm = insp.get("arm") or {}
    base = _num(arm, "base_position", "inspection.arm", 3)
    yaw = np.deg2rad(float(arm.get("base_yaw_deg", 0.0)))
    T_world_base = rot_z(yaw)
    T_world_base[:3, 3] = base
    tt_pos = _num(insp.get("turntable") or {}, "position", "inspection.turntable", 3)
    obstacles: list[Obstacle] = []
    tt = site.get("turntable") or {}
    r, th = _num(tt, "radius", f"{w}: turntable"), _num(tt, "thickness", f"{w}: turntable")
    obstacles.append(cylinder_obstacle("turntable", tt_pos[:2], r, tt_pos[2] - th, tt_pos[2]))
    b = site.get("bench") or {}
    sz = _num(b, "size_xy", f"{w}: bench", 2)
    top = tt_pos[2] - _num(b, "top_below_plate", f"{w}: bench")
    bt = _num(b, "thickness", f"{w}: bench")
    obstacles.append(box_obstacle("bench", [tt_pos[0], tt_pos[1], top - bt / 2],
                                  [sz[0], sz[1], bt]))
    for i, bx in enumerate(site.get("boxes") or []):
        where = f"{w}: boxes[{i}]"
        obstacles.append(box_obstacle(str(bx.get("name", f"box-{i}")),
                                      _num(bx, "center", where, 3), _num(bx, "size", where, 3)))
    for i, cy in enumerate(site.get("cylinders") or []):
        where = f"{w}: cylinders[{i}]"
        z = _num(cy, "z", where, 2)
        obstacles.append(cylinder_obstacle(str(cy.get("name", f"cylinder-{i}")),
                                           _num(cy, "center_xy", where, 2),
                                           _num(cy, "radius", where), z[0], z[1]))
    acc = arm.get("max_accel")
    ws = site.get("workspace")
    workspace = None
    if ws is not None:
        lo = base + _num(ws, "lo", f"{w}: workspace", 3)
        hi = base + _num(ws, "hi", f"{w}: workspace", 3)
        workspace = (lo, hi)
    return InspectionSite(
        T_world_base=T_world_base, turntable_position=tt_pos, obstacles=obstacles,
        clearance=float(site.get("clearance", 0.01)),
        self_clearance=float(site.get("self_clearance", 0.0)),
        speed_scale=float(arm.get("speed_scale", 1.0)),
        acceleration=None if acc is None else np.broadcast_to(
            np.asarray(acc, dtype=np.float64), (7,)).copy(),
        workspace=workspace)
