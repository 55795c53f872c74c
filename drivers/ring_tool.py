"""The ring inspection tool's geometry (``config/robots/ring_tool.yaml``).

Why in drivers/: the TCP is a fact of the hardware that the controller, the planner and the
simulator must all agree on, so it is read in one place, next to the other device facts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from drivers.config_files import config_path


def load_ring_tool_config(path: Path | str | None = None) -> dict:
    """The ring tool's geometry (``config/robots/ring_tool.yaml``), with ``T_flange_tcp`` as 4×4."""
    p = Path(path) if path is not None else config_path("robots", "ring_tool.yaml")
    cfg = yaml.safe_load(p.read_text())
    if not isinstance(cfg, dict) or "T_flange_tcp" not in cfg:
        raise ValueError(f"{p}: missing field 'T_flange_tcp'")
    T = np.asarray(cfg["T_flange_tcp"], dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9):
        raise ValueError(f"{p}: T_flange_tcp must be a 4×4 rigid transform")
    cfg["T_flange_tcp"] = T
    return cfg
