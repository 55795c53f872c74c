"""The standard 3DGS PLY layout, so common splat viewers open what we train.

One ``vertex`` element of float32 properties, binary little endian: x y z, nx ny nz (zero),
f_dc_0..2 (SH DC), f_rest_* (channel-major: all bases of red, then green, then blue, as the
reference implementation writes them), opacity (logit), scale_0..2 (log), rot_0..3
(w x y z). Values are stored raw, so writing and reading gives back the same bits.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from reconstruction.splats.model import Splats


class PlyError(ValueError):
    """A PLY file is not a readable 3DGS splat file; the message says why."""


def _names(n_rest: int) -> list[str]:
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
            + [f"f_rest_{i}" for i in range(n_rest)]
            + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def to_array(s: Splats) -> np.ndarray:
    """[N, F] float32 in the PLY's column order."""
    n = len(s)
    cols = [s.means, torch.zeros(n, 3), s.sh0.reshape(n, 3),
            s.shN.transpose(1, 2).reshape(n, -1), s.logit_opacities[:, None], s.log_scales,
            s.quats]
    return torch.cat([c.detach().cpu().float() for c in cols], 1).numpy()


def write_ply(path: str | Path, s: Splats, *, overwrite: bool = False) -> Path:
    """Write ``s``; refuses to replace an existing file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; refusing to overwrite it (choose another --out)")
    data = np.ascontiguousarray(to_array(s), dtype="<f4")
    names = _names(s.shN.shape[1] * 3)
    header = ("ply\nformat binary_little_endian 1.0\n"
              "comment Botany-Bot 3D Gaussian splats (3DGS layout)\n"
              f"element vertex {len(data)}\n"
              + "".join(f"property float {n}\n" for n in names) + "end_header\n")
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(data.tobytes())
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    return path


def _parse_header(raw: bytes, path: Path) -> tuple[int, list[str], int]:
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise PlyError(f"{path}: not a PLY file (no 'ply' magic or no end_header)")
    try:
        lines = raw[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError as e:
        raise PlyError(f"{path}: PLY header is not ASCII") from e
    n, names, element = None, [], None
    for ln in lines:
        tok = ln.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if tok[1:] != ["binary_little_endian", "1.0"]:
                raise PlyError(f"{path}: format {' '.join(tok[1:])} is not supported "
                               "(3DGS files are binary_little_endian 1.0)")
        elif tok[0] == "element":
            element = tok[1]
            if element != "vertex":
                raise PlyError(f"{path}: element {element!r} is not supported (only vertex)")
            try:
                n = int(tok[2])
            except (IndexError, ValueError) as e:
                raise PlyError(f"{path}: bad element line {ln!r}") from e
            if n < 0:
                raise PlyError(f"{path}: negative vertex count {n}")
        elif tok[0] == "property":
            if element != "vertex" or len(tok) != 3 or tok[1] not in ("float", "float32"):
                raise PlyError(f"{path}: property line {ln!r} is not a float vertex property")
            names.append(tok[2])
        else:
            raise PlyError(f"{path}: unexpected header line {ln!r}")
    if n is None:
        raise PlyError(f"{path}: no vertex element")
    return n, names, end + len(b"end_header\n")


def read_ply(path: str | Path) -> Splats:
    """Read a 3DGS PLY (ours or another tool's with the standard property names)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such splat file")
    raw = path.read_bytes()
    n, names, offset = _parse_header(raw, path)
    n_rest = sum(1 for x in names if x.startswith("f_rest_"))
    if n_rest % 3 or round((n_rest // 3 + 1) ** 0.5) ** 2 != n_rest // 3 + 1:
        raise PlyError(f"{path}: {n_rest} f_rest_* properties is not 3·((d+1)²−1) for an SH "
                       "degree d")
    want = set(_names(n_rest)) - {"nx", "ny", "nz"}
    missing = sorted(want - set(names), key=_names(n_rest).index)
    if missing:
        raise PlyError(f"{path}: missing propert{'y' if len(missing) == 1 else 'ies'} "
                       f"{', '.join(missing)}")
    stride = 4 * len(names)
    have = len(raw) - offset
    if have != n * stride:
        what = "truncated" if have < n * stride else "has trailing bytes"
        raise PlyError(f"{path}: {what}: header says {n} vertices × {stride} bytes = "
                       f"{n * stride} bytes of data, file has {have}")
    data = np.frombuffer(raw, dtype="<f4", count=n * len(names), offset=offset)
    data = data.reshape(n, len(names))
    if not np.isfinite(data).all():
        bad = int((~np.isfinite(data)).any(1).sum())
        raise PlyError(f"{path}: {bad} vertices have non-finite values")
    col = {name: i for i, name in enumerate(names)}

    def cols(keys):
        return torch.from_numpy(data[:, [col[k] for k in keys]].copy())

    k1 = n_rest // 3
    rest = cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(n, 3, k1).transpose(1, 2)
    return Splats(
        means=cols(["x", "y", "z"]),
        quats=cols(["rot_0", "rot_1", "rot_2", "rot_3"]),
        log_scales=cols(["scale_0", "scale_1", "scale_2"]),
        logit_opacities=cols(["opacity"])[:, 0].contiguous(),
        sh0=cols(["f_dc_0", "f_dc_1", "f_dc_2"]).reshape(n, 1, 3),
        shN=rest.contiguous(),
    )
