"""Build the simulated station from a station description (``config/station.sim.yaml``).

``build_sim_station`` is what ``driver: sim`` means: it makes the world (plant, sites,
lightbox) and one twin per device, all sharing one clock, one fault plan and seeded noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.interfaces import CameraIntrinsics, Device
from sim.clock import SimClock
from sim.faults import FaultPlan
from sim.plants.generator import build_plant
from sim.render.scene import SensorNoise
from sim.twins import SimCamera, SimOperator, SimStereoCamera, SimTurntable
from sim.world import SimConfigError, SimWorld, inspection_site, rot_z, scan_site, translation


def _get(d: dict, key: str, where: str, kind=None):
    if not isinstance(d, dict) or key not in d:
        raise SimConfigError(f"{where}: missing field {key!r}")
    v = d[key]
    if kind is not None and not isinstance(v, kind):
        raise SimConfigError(
            f"{where}.{key}: expected {getattr(kind, '__name__', kind)}, "
            f"got {type(v).__name__} {v!r}"
        )
    return v


def _vec(d: dict, key: str, where: str, n: int = 3) -> np.ndarray:
    v = _get(d, key, where, list)
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise SimConfigError(f"{where}.{key}: expected {n} numbers, got {v!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise SimConfigError(f"{where}.{key}: expected {n} finite numbers, got {v!r}")
    return a


def aim(eye: np.ndarray, target: np.ndarray, *, baseline_up: bool, where: str) -> np.ndarray:
    """T_world_cam of an OpenCV camera at ``eye`` looking at ``target``.

    ``baseline_up`` mounts it on its side (the ZED 2 stood vertically): the image x axis — the
    stereo baseline — points up; otherwise the image y axis points down as usual.
    """
    z = target - eye
    if np.linalg.norm(z) < 1e-6:
        raise SimConfigError(f"{where}: look_at equals the eye position")
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    side = up - z * (up @ z)
    if np.linalg.norm(side) < 1e-6:
        raise SimConfigError(f"{where}: camera looks straight up or down; give another look_at")
    side /= np.linalg.norm(side)
    if baseline_up:
        x = side
        y = np.cross(z, x)
    else:
        y = -side
        x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def _intrinsics(d: dict, resolution, where: str) -> CameraIntrinsics:
    try:
        w, h = (int(v) for v in resolution)
    except (TypeError, ValueError):
        raise SimConfigError(
            f"{where}.resolution: expected [width, height], got {resolution!r}"
        ) from None
    if w <= 0 or h <= 0:
        raise SimConfigError(f"{where}.resolution: width and height must be positive, got {w}×{h}")
    dist = d.get("dist", [0, 0, 0, 0, 0])
    try:
        return CameraIntrinsics(
            w,
            h,
            float(_get(d, "fx", where)),
            float(_get(d, "fy", where)),
            float(_get(d, "cx", where)),
            float(_get(d, "cy", where)),
            tuple(float(x) for x in dist),
        )
    except (TypeError, ValueError) as e:
        raise SimConfigError(f"{where}: {e}") from None


@dataclass
class SimStation:
    world: SimWorld
    scan_turntable: SimTurntable
    stereo_cameras: list[SimStereoCamera]
    inspection_turntable: SimTurntable
    inspection_camera: SimCamera
    faults: FaultPlan
    arm: Device | None = None
    tool: Device | None = None
    operator: SimOperator | None = None
    extra: dict = field(default_factory=dict)

    def devices(self) -> dict[str, Device]:
        devs: dict[str, Device] = {
            self.scan_turntable.name: self.scan_turntable,
            self.inspection_turntable.name: self.inspection_turntable,
            self.inspection_camera.name: self.inspection_camera,
        }
        for s in self.stereo_cameras:
            devs[s.name] = s
        for d in (self.arm, self.tool, self.operator):
            if d is not None:
                devs[d.name] = d
        return devs

    def scan_eyes(self) -> list[SimCamera]:
        return [eye for s in self.stereo_cameras for eye in (s.left, s.right)]

    def __enter__(self):
        for d in self.devices().values():
            d.connect()
        return self

    def __exit__(self, *exc):
        for d in self.devices().values():
            d.close()
        return False


def _turntable(cfg: dict, where: str, world: SimWorld, site: str, rng, faults) -> SimTurntable:
    kw = {
        k: float(cfg[k])
        for k in ("max_speed", "max_accel", "settle_time", "repeatability_deg")
        if k in cfg
    }
    if "ticks_per_rev" in cfg:
        kw["ticks_per_rev"] = int(cfg["ticks_per_rev"])
    return SimTurntable(
        str(_get(cfg, "name", where, str)), world, site, rng=rng, faults=faults, **kw
    )


def build_sim_station(
    cfg: dict, *, plant_name: str | None = None, seed: int | None = None, with_arm: bool = True
) -> SimStation:
    """The simulated station described by ``cfg`` (a parsed station.sim.yaml)."""
    sim_cfg = cfg.get("sim", {}) or {}
    seed = int(sim_cfg.get("seed", 0) if seed is None else seed)
    plant = build_plant(plant_name or str(sim_cfg.get("plant", "pepper-1")), seed)
    rng = np.random.default_rng(seed)
    streams = iter(rng.spawn(64))

    scan = _get(cfg, "scan", "station")
    insp = _get(cfg, "inspection", "station")
    scan_tt = _get(scan, "turntable", "scan")
    insp_tt = _get(insp, "turntable", "inspection")
    sites = {
        "scan": scan_site(_vec(scan_tt, "position", "scan.turntable")),
        "inspection": inspection_site(_vec(insp_tt, "position", "inspection.turntable")),
    }

    placement = sim_cfg.get("placement", {}) or {}
    offset = np.asarray(placement.get("offset_xy", [0.0, 0.0]), dtype=np.float64)
    T_turntable_plant = translation([offset[0], offset[1], 0.0]) @ rot_z(
        np.deg2rad(float(placement.get("yaw_deg", 0.0)))
    )
    render_cfg = sim_cfg.get("render", {}) or {}
    noise = SensorNoise(**{k: float(v) for k, v in render_cfg.items()})
    world = SimWorld(
        plant, sites, T_turntable_plant=T_turntable_plant, noise=noise, clock=SimClock()
    )
    faults = FaultPlan()

    scan_turntable = _turntable(scan_tt, "scan.turntable", world, "scan", next(streams), faults)
    inspection_turntable = _turntable(
        insp_tt, "inspection.turntable", world, "inspection", next(streams), faults
    )

    exposure = float(scan.get("exposure", 0.01))
    stereo = []
    for i, sc in enumerate(_get(scan, "stereo_cameras", "scan", list)):
        where = f"scan.stereo_cameras[{i}]"
        name = str(_get(sc, "name", where, str))
        res = _get(sc, "resolution", where, list)
        mount = _get(sc, "mount", where, dict)
        baseline = float(_get(sc, "baseline", where))
        if baseline <= 0:
            raise SimConfigError(f"{where}.baseline: must be positive, got {baseline}")
        T_left = aim(
            _vec(mount, "left_eye", f"{where}.mount"),
            _vec(mount, "look_at", f"{where}.mount"),
            baseline_up=bool(mount.get("baseline_up", True)),
            where=f"{where}.mount",
        )
        T_right = T_left @ translation([baseline, 0.0, 0.0])
        eyes = []
        for side, T in (("left", T_left), ("right", T_right)):
            K = _intrinsics(_get(sc, side, where, dict), res, f"{where}.{side}")
            eyes.append(
                SimCamera(
                    f"{name}/{side}",
                    world,
                    "scan",
                    K,
                    T,
                    exposure=exposure,
                    rng=next(streams),
                    faults=faults,
                )
            )
        stereo.append(SimStereoCamera(name, eyes[0], eyes[1], faults=faults))

    cam_cfg = _get(insp, "camera", "inspection")
    mount = _get(cam_cfg, "mount", "inspection.camera", dict)
    T_brio = aim(
        _vec(mount, "eye", "inspection.camera.mount"),
        _vec(mount, "look_at", "inspection.camera.mount"),
        baseline_up=bool(mount.get("baseline_up", False)),
        where="inspection.camera.mount",
    )
    brio = SimCamera(
        str(_get(cam_cfg, "name", "inspection.camera", str)),
        world,
        "inspection",
        _intrinsics(
            _get(cam_cfg, "intrinsics", "inspection.camera", dict),
            _get(cam_cfg, "resolution", "inspection.camera", list),
            "inspection.camera",
        ),
        T_brio,
        exposure=float(cam_cfg.get("exposure", 0.008)),
        rng=next(streams),
        faults=faults,
    )

    station = SimStation(world, scan_turntable, stereo, inspection_turntable, brio, faults)
    if with_arm:
        from sim.robot_site import attach_arm  # the arm and its contact world

        attach_arm(station, insp)
    op = cfg.get("operator")
    if op:
        station.operator = _operator(op, station, seed, next(streams))
    return station


def _operator(cfg: dict, station: SimStation, seed: int, rng) -> SimOperator:
    """The simulated operator; it can clamp the board the station file names on the arm."""
    board_file = cfg.get("calibration_board")
    mount = None
    if board_file and station.arm is not None:
        def mount():
            from drivers.config_files import config_path
            from plans.hand_eye_board import load_calibration_board
            from sim.arm_marker import mount_calibration_board

            return mount_calibration_board(
                station, load_calibration_board(config_path(board_file)), seed=seed)

    return SimOperator(str(_get(cfg, "name", "operator", str)), station.world,
                       mount_board=mount, rng=rng, faults=station.faults)
