"""Hand-eye calibration as the station does it: the operator clamps the board, the arm shows
it to the inspection camera (plans/hand_eye.py), the operator takes it off again.

Shared by the set-up command (``botanybot calibrate hand-eye``, whose file a station file
names as ``inspection.camera.hand_eye``) and by a run's ``registering.hand_eye`` step when
the station file names none.  Every device command goes through ``call`` (the run's journaled
bus, or a direct call), so the same interlocks and the same journal apply.
"""

from __future__ import annotations

import json
from pathlib import Path

from drivers.atomic_files import fsync_write
from drivers.interfaces import DeviceError

OPERATOR_TIMEOUT_S = 600.0
PLANNING_TIME_S = 20.0  # per board move (an upper bound: easy moves take milliseconds)


def direct_call(device, command, *args, **kwargs):
    """A ``call`` without a journal (the set-up command run outside a run)."""
    return getattr(device, command)(*args, **kwargs)


def board_of(station_cfg: dict):
    """The calibration board the station file's operator clamps (default: the repo's board)."""
    from drivers.config_files import config_path
    from plans.hand_eye_board import load_calibration_board

    name = (station_cfg.get("operator") or {}).get("calibration_board")
    return load_calibration_board(config_path(name) if name else None)


def calibrate_hand_eye(devices, station_cfg: dict, *, call=direct_call, poses: int = 10,
                       seed: int = 0, note=None):
    """Clamp the board, run the hand-eye routine, take the board off: a ``HandEyeRun``.

    The board comes off even when the routine fails (then the routine's error is raised; a
    failure to take the board off is only ``note``d).  The arm ends where it started.
    """
    from plans.hand_eye import hand_eye_at_site
    from plans.site import load_inspection_site

    op, arm, cam = devices.operator, devices.arm, devices.inspection_camera
    if op is None:
        raise ValueError("the station file has no operator: nobody can clamp the hand-eye "
                         "board (add an `operator:` device)")
    if arm is None:
        raise ValueError("hand-eye calibration needs the arm, and this station has none")
    board, site = board_of(station_cfg), load_inspection_site(station_cfg)
    call(op, "mount_board", timeout=OPERATOR_TIMEOUT_S)
    try:
        he = hand_eye_at_site(arm, cam, site, board, poses=poses, seed=seed,
                              execute=lambda traj: call(arm, "execute", traj),
                              capture=lambda: call(cam, "capture"),
                              planning_time_s=PLANNING_TIME_S)
    except BaseException:
        try:
            call(op, "remove_board", timeout=OPERATOR_TIMEOUT_S)
        except DeviceError as e:
            if note:
                note(f"taking the hand-eye board off failed after the routine failed: {e}")
        raise
    call(op, "remove_board", timeout=OPERATOR_TIMEOUT_S)
    return he


def write_result(he, path: Path, *, source: str, station: str | None = None) -> None:
    """The hand-eye file (what ``plans.hand_eye.read_T_base_cam`` reads) with where it came
    from and which views were used."""
    doc = he.result.summary()
    doc.update(source=source, station=station, views_planned=len(he.seen),
               views_seen=int(sum(he.seen)))
    fsync_write(path, (json.dumps(doc, indent=2) + "\n").encode())
