"""Input clouds: a point-cloud PLY, a 3DGS ``splats.ply`` (Gaussian centres), or text.

Everything comes back in metres with z up (see :func:`to_metres_z_up`), together with a
``keep`` mask over the input rows so labels can be written in input order.  Rows that are
not finite, and Gaussians that are nearly transparent, are kept out (label −1).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruction.twin.ply import read_ply

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
UPS = ("x", "y", "z", "-x", "-y", "-z")
SH_C0 = 0.28209479177387814  # degree-0 spherical-harmonic constant (3DGS colour = 0.5 + C0·f_dc)
MIN_OPACITY = 0.1  # Gaussians fainter than this are floaters, not surface


@dataclass
class Cloud:
    """``points`` (n, 3) m, z up; ``colors`` (n, 3) in [0, 1] or None; ``keep`` (n_input,)
    bool: which input rows these are."""

    points: np.ndarray
    colors: np.ndarray | None
    keep: np.ndarray
    kind: str  # "points" or "splats"
    R_input_zup: np.ndarray  # 3×3 rotation taking the input axes to z-up axes
    # a splat model's rendered surface: the Gaussian centres (N, 3) m, z up (NaN rows where
    # not finite); ``points`` are then surface points and labels go back to these centres
    gaussians: np.ndarray | None = None

    @property
    def n_input(self) -> int:
        return len(self.keep)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def read_raw(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, str]:
    """(xyz (n,3), rgb (n,3) in [0,1] or None, valid mask (n,), kind) in input units/axes."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"input cloud {path} does not exist")
    suf = path.suffix.lower()
    if suf == ".ply":
        v, _ = read_ply(path)
        if not all(k in v for k in ("x", "y", "z")):
            raise ValueError(f"{path}: PLY vertices have no x, y, z")
        xyz = np.stack([v["x"], v["y"], v["z"]], 1)
        valid = np.ones(len(xyz), bool)
        if all(f"f_dc_{i}" in v for i in range(3)):  # 3DGS layout
            rgb = np.clip(0.5 + SH_C0 * np.stack([v[f"f_dc_{i}"] for i in range(3)], 1), 0, 1)
            if "opacity" in v:
                with np.errstate(over="ignore", invalid="ignore"):
                    valid &= _sigmoid(v["opacity"]) >= MIN_OPACITY
            return xyz, rgb, valid, "splats"
        rgb = None
        for names in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green",
                                                                    "diffuse_blue")):
            if all(k in v for k in names):
                rgb = np.stack([v[k] for k in names], 1)
                rgb = rgb / 255.0 if np.nanmax(rgb, initial=0) > 1.0 else rgb
                break
        return xyz, rgb, valid, "points"
    if suf in (".xyz", ".txt"):
        rows = []
        with open(path) as f:
            for ln, line in enumerate(f, 1):
                s = line.split("#", 1)[0].replace(",", " ").split()
                if not s:
                    continue
                if len(s) not in (3, 6):
                    raise ValueError(f"{path}:{ln}: expected 'x y z [r g b]', got {len(s)} "
                                     "values")
                try:
                    rows.append([float(t) for t in s] + ([np.nan] * 3 if len(s) == 3 else []))
                except ValueError:
                    raise ValueError(f"{path}:{ln}: not a number in {line.strip()!r}") from None
        a = np.array(rows, dtype=np.float64).reshape(-1, 6)
        rgb = a[:, 3:] if len(a) and np.isfinite(a[:, 3:]).all() else None
        if rgb is not None and rgb.max(initial=0) > 1.0:
            rgb = rgb / 255.0
        return a[:, :3], rgb, np.ones(len(a), bool), "points"
    raise ValueError(f"{path}: unknown cloud format {suf!r} (want .ply, .xyz or .txt)")


def up_rotation(up: str) -> np.ndarray:
    """The rotation taking input axes to axes where ``up`` becomes +z (right-handed)."""
    if up not in UPS:
        raise ValueError(f"--up must be one of {', '.join(UPS)}, not {up!r}")
    axis = {"x": 0, "y": 1, "z": 2}[up[-1]]
    sign = -1.0 if up.startswith("-") else 1.0
    new_z = np.zeros(3)
    new_z[axis] = sign
    new_x = np.zeros(3)
    new_x[(axis + 1) % 3] = 1.0
    new_y = np.cross(new_z, new_x)
    return np.stack([new_x, new_y, new_z])  # rows: new axes in input coordinates


def load_cloud(path: str | Path, units: str = "m", up: str = "z") -> Cloud:
    """Read ``path`` and bring it to metres, z up; non-finite rows are left out."""
    if units not in UNITS:
        raise ValueError(f"--units must be one of {', '.join(UNITS)}, not {units!r}")
    xyz, rgb, valid, kind = read_raw(path)
    valid = valid & np.isfinite(xyz).all(1)
    if rgb is not None:
        rgb = np.where(np.isfinite(rgb), rgb, 0.5)
    R = up_rotation(up)
    pts = (xyz[valid] * UNITS[units]) @ R.T
    return Cloud(pts, None if rgb is None else rgb[valid], valid, kind, R)


def load_input(path: str | Path, units: str = "m", up: str = "z",
               splat_surface: bool = True) -> Cloud:
    """:func:`load_cloud`, except that a 3DGS ``splats.ply`` becomes the surface its model
    renders (see ``splatsurface``) unless ``splat_surface`` is False (the raw centres)."""
    cloud = load_cloud(path, units, up)
    if cloud.kind != "splats" or not splat_surface:
        return cloud
    from reconstruction.twin.splatsurface import surface_from_splats

    xyz, _, _, _ = read_raw(path)
    s = surface_from_splats(path, cloud.R_input_zup, UNITS[units])
    pts = (s.points * UNITS[units]) @ cloud.R_input_zup.T
    with np.errstate(invalid="ignore"):
        cen = (xyz * UNITS[units]) @ cloud.R_input_zup.T
    cen[~np.isfinite(xyz).all(1)] = np.nan
    return Cloud(pts, s.colors, np.ones(len(pts), bool), "splats", cloud.R_input_zup,
                 gaussians=cen)
