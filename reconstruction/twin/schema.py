"""The JSON Schema of ``twin.json`` (written beside it as ``twin.schema.json``)."""

from __future__ import annotations

from reconstruction.twin.model import CLASSES

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_NUM = {"type": ["number", "null"]}

TWIN_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "https://botany-bot/schemas/twin.schema.json",
    "title": "Botany-Bot digital twin",
    "description": "P = {X_i}: plant components in the plant frame W (origin at the pot's "
                   "bottom centre, z up), SI units (m, m²). Components are ordered from the "
                   "bottom of the main stem to the top; ids are 1..N in that order.",
    "type": "object",
    "required": ["format", "version", "units", "frame_source", "T_input_plant", "input",
                 "detector", "components", "notes"],
    "properties": {
        "format": {"const": "botany-bot-twin"},
        "version": {"const": 1},
        "units": {"const": "m"},
        "frame_source": {"enum": ["pot", "stem_base"]},
        "T_input_plant": {"description": "pose of W in the input frame (after unit scaling)",
                          "type": "array", "minItems": 4, "maxItems": 4,
                          "items": {"type": "array", "items": {"type": "number"},
                                    "minItems": 4, "maxItems": 4}},
        "input": {"type": "object", "required": ["path", "kind", "n_points", "units", "up"],
                  "properties": {"path": {"type": "string"},
                                 "kind": {"enum": ["points", "splats"]},
                                 "n_points": {"type": "integer", "minimum": 0},
                                 "units": {"enum": ["m", "cm", "mm"]},
                                 "up": {"enum": ["x", "y", "z", "-x", "-y", "-z"]}}},
        "detector": {"enum": ["ours", "paper"]},
        "labels": {"type": "string", "description": "labels.txt: one component id per input "
                                                    "point, −1 none"},
        "notes": {"type": "array", "items": {"type": "string"}},
        "components": {"type": "array", "items": {"$ref": "#/$defs/component"}},
    },
    "$defs": {
        "component": {
            "type": "object",
            "required": ["id", "class", "centre", "direction", "n_points", "ply"],
            "properties": {
                "id": {"type": "integer", "minimum": 1},
                "class": {"enum": list(CLASSES)},
                "centre": _VEC3,
                "direction": _VEC3,
                "n_points": {"type": "integer", "minimum": 0},
                "ply": {"type": "string"},
                "parent": {"type": ["integer", "null"]},
                "score": {"type": "number", "minimum": 0, "maximum": 1},
                "normal": {"oneOf": [_VEC3, {"type": "null"}]},
                "base": {"oneOf": [_VEC3, {"type": "null"}]},
                "mesh_ply": {"type": ["string", "null"]},
                "shape": {"oneOf": [{"type": "null"}, {
                    "type": "object",
                    "required": ["length", "width", "area", "height", "method"],
                    "properties": {"length": _NUM, "width": _NUM, "area": _NUM,
                                   "height": _NUM, "method": {"enum": ["surface", "paper"]},
                                   "length_obb": _NUM, "width_obb": _NUM,
                                   "area_ellipse": _NUM}}]},
                "polyline": {"oneOf": [{"type": "null"}, {
                    "type": "object", "required": ["points", "radius"],
                    "properties": {"points": {"type": "array", "items": _VEC3},
                                   "radius": {"type": "array", "items": {"type": "number"}}}}]},
                "cylinder": {"oneOf": [{"type": "null"}, {
                    "type": "object", "required": ["radius_bottom", "radius_top", "height"],
                    "properties": {"radius_bottom": {"type": "number"},
                                   "radius_top": {"type": "number"},
                                   "height": {"type": "number"}}}]},
            },
        },
    },
}
