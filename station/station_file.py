"""The station file (``station.yaml``): which driver runs each device, and its settings.

Selecting the simulated station is data — ``driver: sim`` on every device — never an
``if sim:`` in controller code.  :func:`open_station` turns a validated file into devices.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from drivers.config_files import config_path
from drivers.interfaces import Camera, Device, OperatorHandoff, StereoCamera, Turntable
from station.yaml_source import ConfigError, Document, load_validated

DRIVERS = {
    "turntable": ["sim", "serial-ascii", "sardauscan", "modbus"],
    "stereo_camera": ["sim", "zed2-uvc"],
    "camera": ["sim", "uvc"],
    "arm": ["sim", "yumi-egm"],
    "tool": ["sim", "ring-tool"],
    "operator": ["sim", "console"],
}

_vec3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_pos_num = {"type": "number", "exclusiveMinimum": 0}
_resolution = {
    "type": "array",
    "items": {"type": "integer", "minimum": 1},
    "minItems": 2,
    "maxItems": 2,
}
_lens = {
    "type": "object",
    "required": ["fx", "fy", "cx", "cy"],
    "properties": {
        "fx": _pos_num,
        "fy": _pos_num,
        "cx": {"type": "number"},
        "cy": {"type": "number"},
        "dist": {"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5},
    },
    "additionalProperties": False,
}


def _device(kind: str, props: dict, required=()) -> dict:
    return {
        "type": "object",
        "required": ["name", "driver", *required],
        "properties": {
            "name": {"type": "string", "minLength": 1},
            "driver": {"enum": DRIVERS[kind]},
            "port": {"type": "string"},
            **props,
        },
        "additionalProperties": False,
    }


SCHEMA = {
    "type": "object",
    "required": ["name", "scan", "inspection"],
    "properties": {
        "name": {"type": "string"},
        "scan": {
            "type": "object",
            "required": ["turntable", "stereo_cameras"],
            "properties": {
                "turntable": _device(
                    "turntable",
                    {
                        "position": _vec3,
                        "max_speed": _pos_num,
                        "max_accel": _pos_num,
                        "settle_time": {"type": "number", "minimum": 0},
                        "repeatability_deg": {"type": "number", "minimum": 0},
                        "ticks_per_rev": {"type": "integer", "minimum": 1},
                    },
                ),
                "stereo_cameras": {
                    "type": "array",
                    "minItems": 1,
                    "items": _device(
                        "stereo_camera",
                        {
                            "serial": {"type": "integer"},
                            "resolution": _resolution,
                            "baseline": _pos_num,
                            "left": _lens,
                            "right": _lens,
                            "mount": {"type": "object"},
                        },
                    ),
                },
                "exposure": _pos_num,
            },
            "additionalProperties": False,
        },
        "inspection": {
            "type": "object",
            "required": ["turntable", "camera", "arm", "tool"],
            "properties": {
                "turntable": {"$ref": "#/properties/scan/properties/turntable"},
                "camera": _device(
                    "camera",
                    {
                        "resolution": _resolution,
                        "intrinsics": _lens,
                        "mount": {"type": "object"},
                        "exposure": _pos_num,
                        # T_base_cam from `botanybot calibrate hand-eye` (relative to this
                        # file); none: every run calibrates hand-eye itself
                        "hand_eye": {"type": "string", "minLength": 1},
                    },
                ),
                "arm": _device(
                    "arm",
                    {
                        "urdf": {"type": "string"},
                        "base_position": _vec3,
                        "base_yaw_deg": {"type": "number"},
                        "speed_scale": {"type": "number", "exclusiveMinimum": 0, "maximum": 1},
                        # the safe (parked) pose, controller order, degrees: the inspection
                        # turntable turns only with the arm here
                        "park_deg": {
                            "type": "array",
                            "items": {"type": "number"},
                            "minItems": 7,
                            "maxItems": 7,
                        },
                        "max_accel": {
                            "type": "array",
                            "items": _pos_num,
                            "minItems": 7,
                            "maxItems": 7,
                        },
                    },
                ),
                "tool": _device("tool", {"geometry": {"type": "string"}}),
            },
            "additionalProperties": False,
        },
        # whoever carries the pot between the sites and clamps the hand-eye board
        "operator": _device("operator", {"calibration_board": {"type": "string",
                                                               "minLength": 1}}),
        "sim": {
            "type": "object",
            "properties": {
                "faults": {
                    "type": "array",
                    "items": {
                        "type": "object",
                        "required": ["device", "kind"],
                        "properties": {
                            "device": {"type": "string", "minLength": 1},
                            "kind": {"enum": ["timeout", "fault", "garbage"]},
                            "command": {"type": "string", "minLength": 1},
                            "count": {"type": "integer", "minimum": 1},
                        },
                        "additionalProperties": False,
                    },
                },
            },
        },
    },
    "additionalProperties": False,
}

DEFAULT_STATION = "station.sim.yaml"


@dataclass
class StationDevices:
    """The devices a station file describes, by role — nothing else of the station."""

    scan_turntable: Turntable
    stereo_cameras: list[StereoCamera]
    inspection_turntable: Turntable
    inspection_camera: Camera
    arm: Device | None
    tool: Device | None
    operator: OperatorHandoff | None = None

    def all(self) -> list[Device]:
        devs = [
            self.scan_turntable,
            *self.stereo_cameras,
            self.inspection_turntable,
            self.inspection_camera,
        ]
        return devs + [d for d in (self.arm, self.tool, self.operator) if d is not None]

    def __enter__(self):
        for d in self.all():
            d.connect()
        return self

    def __exit__(self, *exc):
        for d in reversed(self.all()):
            d.close()
        return False


def load_station_file(path: str | Path | None = None) -> Document:
    return load_validated(path or config_path(DEFAULT_STATION), SCHEMA)


def station_path(path: str | Path | None) -> Path:
    """The station file a run uses (the simulated station when none is given)."""
    return Path(path) if path is not None else config_path(DEFAULT_STATION)


def hand_eye_file(path: str | Path | None, doc: Document | None = None) -> Path | None:
    """The hand-eye calibration file the station file names (``inspection.camera.hand_eye``,
    relative to the station file), or None when it names none."""
    doc = doc or load_station_file(path)
    name = doc.data["inspection"]["camera"].get("hand_eye")
    if name is None:
        return None
    p = Path(name)
    return p if p.is_absolute() else Path(doc.path).parent / p


def _drivers(doc: Document) -> list[tuple[tuple, str, str]]:
    d = doc.data
    out = [
        (("scan", "turntable"), d["scan"]["turntable"]["name"], d["scan"]["turntable"]["driver"])
    ]
    out += [
        (("scan", "stereo_cameras", i), c["name"], c["driver"])
        for i, c in enumerate(d["scan"]["stereo_cameras"])
    ]
    out += [
        (("inspection", k), d["inspection"][k]["name"], d["inspection"][k]["driver"])
        for k in ("turntable", "camera", "arm", "tool")
    ]
    if d.get("operator"):
        out.append((("operator",), d["operator"]["name"], d["operator"]["driver"]))
    return out


def eye_names(data: dict) -> list[str]:
    """The scan eyes a station file describes, as frames name them (``<camera>/left``)."""
    return [f"{c['name']}/{side}" for c in data["scan"]["stereo_cameras"]
            for side in ("left", "right")]


def _device_names(data: dict) -> list[str]:
    names = [data["scan"]["turntable"]["name"]]
    names += [c["name"] for c in data["scan"]["stereo_cameras"]]
    names += eye_names(data)
    names += [data["inspection"][k]["name"] for k in ("turntable", "camera", "arm", "tool")]
    if data.get("operator"):
        names.append(data["operator"]["name"])
    return names


def _check_faults(doc: Document) -> list[dict]:
    """The ``sim.faults`` list (dry runs arm device faults from the station file)."""
    faults = (doc.data.get("sim") or {}).get("faults") or []
    names = _device_names(doc.data)
    for i, f in enumerate(faults):
        if f["device"] not in names:
            raise ConfigError(doc.path, doc.line_of(("sim", "faults", i, "device")),
                              f"sim.faults[{i}].device",
                              f"no device {f['device']!r} on this station "
                              f"(devices: {', '.join(names)})")
    return faults


def open_station(
    path: str | Path | None = None,
    *,
    plant: str | None = None,
    seed: int | None = None,
    with_arm: bool = True,
) -> StationDevices:
    """Devices for the station file at ``path`` (default: the simulated station)."""
    doc = load_station_file(path)
    drivers = _drivers(doc)
    real = [(p, n, drv) for p, n, drv in drivers if drv != "sim"]
    if real:
        p, name, drv = real[0]
        raise ConfigError(
            doc.path,
            doc.line_of(p + ("driver",)),
            ".".join(map(str, p)) + ".driver",
            f"driver {drv!r} for {name!r} is not built yet; only 'sim' runs today",
        )
    from sim.station import build_sim_station  # the one door from the controller into sim

    faults = _check_faults(doc)
    sim = build_sim_station(doc.data, plant_name=plant, seed=seed, with_arm=with_arm)
    for f in faults:
        sim.faults.inject(f["device"], f["kind"], f.get("command", "*"), int(f.get("count", 1)))
    return StationDevices(
        sim.scan_turntable,
        list(sim.stereo_cameras),
        sim.inspection_turntable,
        sim.inspection_camera,
        sim.arm,
        sim.tool,
        sim.operator,
    )
