"""Minimal PLY reading and writing with numpy (ascii and binary little/big endian).

Why our own: the twin needs only vertex properties (positions, colours, 3DGS fields) and
triangle faces, and ``plyfile`` is not a dependency.  Reading returns the vertex element as
a dict of 1-D arrays keyed by property name; faces (if any) as an (F, 3) int array.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _parse_header(f, path) -> tuple[str, list]:
    if f.readline().strip() != b"ply":
        raise ValueError(f"{path}: not a PLY file (no 'ply' magic)")
    fmt, elements = None, []
    while True:
        line = f.readline()
        if not line:
            raise ValueError(f"{path}: PLY header has no end_header")
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise ValueError(f"{path}: PLY property before any element")
            if words[1] == "list":
                elements[-1][2].append((words[4], "list", _TYPES[words[2]], _TYPES[words[3]]))
            else:
                if words[1] not in _TYPES:
                    raise ValueError(f"{path}: unknown PLY type {words[1]!r}")
                elements[-1][2].append((words[2], _TYPES[words[1]]))
        elif words[0] == "end_header":
            break
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements


def read_ply(path: str | Path) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """(vertex properties, faces or None) of the PLY at ``path``."""
    path = Path(path)
    with open(path, "rb") as f:
        fmt, elements = _parse_header(f, path)
        body = f.read()
    vertex, faces = None, None
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        for name, count, props in elements:
            if any(p[1] == "list" for p in props):
                rows = []
                for _ in range(count):
                    n = int(tokens[pos])
                    rows.append([int(t) for t in tokens[pos + 1:pos + 1 + n]])
                    pos += 1 + n
                if name == "face":
                    faces = _triangulate(rows)
                continue
            k = len(props)
            arr = np.array(tokens[pos:pos + k * count], dtype=np.float64).reshape(count, k)
            pos += k * count
            if name == "vertex":
                vertex = {p[0]: arr[:, j] for j, p in enumerate(props)}
    else:
        end = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for name, count, props in elements:
            if any(p[1] == "list" for p in props):
                if name != "face" or len(props) != 1:
                    break  # an element we cannot skip without parsing; vertices come first
                _, _, tcount, tidx = props[0]
                # fast path: all triangles
                rec = np.dtype([("n", end + tcount), ("i", end + tidx, (3,))])
                if count and np.frombuffer(body, end + tcount, 1, pos)[0] == 3:
                    arr = np.frombuffer(body, rec, count, pos)
                    if np.all(arr["n"] == 3):
                        faces = arr["i"].astype(np.int64)
                        pos += rec.itemsize * count
                        continue
                raise ValueError(f"{path}: only triangle faces are supported")
            dt = np.dtype([(p[0], end + p[1]) for p in props])
            if len(body) < pos + dt.itemsize * count:
                raise ValueError(f"{path}: PLY body is shorter than its header says")
            arr = np.frombuffer(body, dt, count, pos)
            pos += dt.itemsize * count
            if name == "vertex":
                vertex = {p[0]: arr[p[0]].astype(np.float64) for p in props}
    if vertex is None:
        raise ValueError(f"{path}: PLY has no vertex element")
    return vertex, faces


def _triangulate(rows: list[list[int]]) -> np.ndarray:
    tris = [[r[0], r[i], r[i + 1]] for r in rows for i in range(1, len(r) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def write_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None,
              faces: np.ndarray | None = None, extra: dict[str, np.ndarray] | None = None):
    """Binary little-endian PLY: float x,y,z (+ uchar red,green,blue from ``colors`` in
    [0, 1]) (+ float ``extra`` properties) (+ triangle ``faces``)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    for k in extra or {}:
        fields.append((k, "<f4"))
    arr = np.zeros(len(pts), dtype=fields)
    arr["x"], arr["y"], arr["z"] = pts.T
    if colors is not None:
        c = np.clip(np.round(np.asarray(colors, dtype=np.float64).reshape(-1, 3) * 255), 0, 255)
        arr["red"], arr["green"], arr["blue"] = c.astype(np.uint8).T
    for k, v in (extra or {}).items():
        arr[k] = v
    names = {"<f4": "float", "u1": "uchar"}
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(pts)}"]
    head += [f"property {names[t]} {n}" for n, t in fields]
    fc = None if faces is None else np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if fc is not None:
        head += [f"element face {len(fc)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(("\n".join(head) + "\n").encode("ascii"))
        f.write(arr.tobytes())
        if fc is not None:
            rec = np.zeros(len(fc), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rec["n"], rec["i"] = 3, fc
            f.write(rec.tobytes())
