"""Read a plant registration back from the ``registration.json`` its ``write`` made.

A resumed run (a new process) needs the registration the earlier session found without
turning the plate again; ``PlantRegistration.write`` stores every field it needs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _rigid(v, what: str, path: Path) -> np.ndarray:
    T = np.asarray(v, dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-5):
        raise ValueError(f"{path}: {what} is not a rigid 4×4 transform")
    return T


def read_registration(path: str | Path):
    """The ``PlantRegistration`` stored at ``path`` (the calibration details are not kept)."""
    from reconstruction.registration import PlantRegistration

    p = Path(path)
    try:
        d = json.loads(p.read_text())
        reg = PlantRegistration(
            camera=str(d["camera"]),
            T_cam_turntable0=_rigid(d["T_cam_turntable0"], "T_cam_turntable0", p),
            T_turntable_plant=_rigid(d["T_turntable_plant"], "T_turntable_plant", p),
            angles={int(k): float(v) for k, v in d["angles_rad"].items()},
            stop_correction={int(k): float(np.radians(v))
                             for k, v in d["stop_correction_deg"].items()},
            T_base_cam=(_rigid(d["T_base_cam"], "T_base_cam", p) if "T_base_cam" in d
                        else None),
            notes=list(d.get("notes", [])))
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no registration file") from None
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a registration file ({type(e).__name__}: {e})") from None
    return reg
