"""``twin.json`` (+ schema), a PLY per component, ``labels.txt``; and reading them back.

Layout of a twin directory::

    twin.json  twin.schema.json  labels.txt  table.txt
    components/<id>_<class>.ply         the component's points (W, m)
    components/<id>_<class>_mesh.ply    a leaf's fitted surface (vertices + faces)
"""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np

from reconstruction.twin.model import Component, LeafShape, Polyline, PotCylinder, SurfaceMesh, Twin
from reconstruction.twin.ply import read_ply, write_ply
from reconstruction.twin.schema import TWIN_SCHEMA


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


def _v(a):
    return None if a is None else [float(t) for t in np.asarray(a).ravel()]


def twin_to_dict(twin: Twin, input_path: str, input_units: str, input_up: str) -> dict:
    comps = []
    for c in twin.components:
        stem = f"components/{c.id:03d}_{c.cls}"
        d = dict(id=c.id, **{"class": c.cls}, centre=_v(c.centre), direction=_v(c.direction),
                 n_points=int(c.n_points), ply=stem + ".ply", parent=c.parent,
                 score=float(c.score), normal=_v(c.normal), base=_v(c.base),
                 mesh_ply=stem + "_mesh.ply" if c.mesh is not None else None, shape=None,
                 polyline=None, cylinder=None)
        if c.shape is not None:
            s = c.shape
            d["shape"] = dict(length=_f(s.length), width=_f(s.width), area=_f(s.area),
                              height=_f(s.height), method=s.method,
                              length_obb=_f(s.length_obb), width_obb=_f(s.width_obb),
                              area_ellipse=_f(s.area_ellipse))
        if c.polyline is not None:
            d["polyline"] = dict(points=[_v(p) for p in c.polyline.points],
                                 radius=_v(c.polyline.radius))
        if c.cylinder is not None:
            d["cylinder"] = dict(radius_bottom=c.cylinder.radius_bottom,
                                 radius_top=c.cylinder.radius_top, height=c.cylinder.height)
        comps.append(d)
    return {"format": "botany-bot-twin", "version": 1, "units": "m",
            "frame_source": twin.frame_source,
            "T_input_plant": [[float(x) for x in row] for row in twin.T_input_plant],
            "input": {"path": str(input_path), "kind": twin.input_kind,
                      "n_points": int(len(twin.labels)), "units": input_units, "up": input_up},
            "detector": twin.detector, "labels": "labels.txt", "notes": list(twin.notes),
            "components": comps}


def write_twin(twin: Twin, out_dir: str | Path, input_path: str = "", input_units: str = "m",
               input_up: str = "z", table: str | None = None) -> Path:
    """Write the twin directory; returns the path of twin.json."""
    out = Path(out_dir)
    (out / "components").mkdir(parents=True, exist_ok=True)
    doc = twin_to_dict(twin, input_path, input_units, input_up)
    jsonschema.validate(doc, TWIN_SCHEMA)
    for c, d in zip(twin.components, doc["components"], strict=True):
        write_ply(out / d["ply"], c.points)
        if c.mesh is not None:
            write_ply(out / d["mesh_ply"], c.mesh.vertices, faces=c.mesh.faces)
    np.savetxt(out / "labels.txt", twin.labels, fmt="%d")
    (out / "twin.schema.json").write_text(json.dumps(TWIN_SCHEMA, indent=2))
    (out / "twin.json").write_text(json.dumps(doc, indent=2))
    if table is not None:
        (out / "table.txt").write_text(table + "\n")
    return out / "twin.json"


def load_twin(path: str | Path) -> Twin:
    """Read a twin directory (or its twin.json): components with points, leaf meshes,
    stem polylines and the pot cylinder, and the labels if present."""
    p = Path(path)
    if p.is_dir():
        p = p / "twin.json"
    if not p.exists():
        raise FileNotFoundError(f"no twin at {p}")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not JSON: {e}") from None
    try:
        jsonschema.validate(doc, TWIN_SCHEMA)
    except jsonschema.ValidationError as e:
        where = "/".join(str(x) for x in e.absolute_path) or "(top)"
        raise ValueError(f"{p}: {where}: {e.message}") from None
    root = p.parent
    comps = []
    for d in doc["components"]:
        v, _ = read_ply(root / d["ply"])
        pts = np.stack([v["x"], v["y"], v["z"]], 1) if len(v["x"]) else np.zeros((0, 3))
        mesh = None
        if d.get("mesh_ply"):
            mv, mf = read_ply(root / d["mesh_ply"])
            mesh = SurfaceMesh(np.stack([mv["x"], mv["y"], mv["z"]], 1),
                               np.zeros((0, 3), np.int64) if mf is None else mf)
        s = d.get("shape")

        def g(key, s=s):
            return float("nan") if s.get(key) is None else float(s[key])

        shape = None if s is None else LeafShape(g("length"), g("width"), g("area"),
                                                 g("height"), s["method"], g("length_obb"),
                                                 g("width_obb"), g("area_ellipse"))
        pl = d.get("polyline")
        cyl = d.get("cylinder")
        comps.append(Component(
            id=d["id"], cls=d["class"], centre=np.array(d["centre"]),
            direction=np.array(d["direction"]), points=pts, n_points=d["n_points"],
            shape=shape, normal=None if d.get("normal") is None else np.array(d["normal"]),
            base=None if d.get("base") is None else np.array(d["base"]), mesh=mesh,
            polyline=None if pl is None else Polyline(np.array(pl["points"]).reshape(-1, 3),
                                                      np.array(pl["radius"])),
            cylinder=None if cyl is None else PotCylinder(**cyl), parent=d.get("parent"),
            score=float(d.get("score", 1.0))))
    lab_path = root / doc.get("labels", "labels.txt")
    labels = (np.loadtxt(lab_path, dtype=np.int64, ndmin=1) if lab_path.exists()
              and lab_path.stat().st_size else np.zeros(0, np.int64))
    return Twin(comps, labels, np.array(doc["T_input_plant"]), doc["frame_source"], "m", "z",
                input_path=doc["input"]["path"], input_kind=doc["input"]["kind"],
                detector=doc["detector"], notes=list(doc["notes"]))
