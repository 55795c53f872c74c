"""Recipes: what one run does (scan, masking, reconstruction, which leaves, how hard to retry).

A recipe is YAML validated against :data:`SCHEMA` with :mod:`station.yaml_source`, so every
error names the file, the line, the field and what was expected.  :func:`load_recipe` returns
the recipe with every default filled in; that resolved form is what a run stores as
``runs/<run-id>/recipe.yaml``, so a resumed run reads exactly what the first one ran.
"""

from __future__ import annotations

import copy
from pathlib import Path

import yaml

from drivers.config_files import CONFIG_DIR
from station.yaml_source import ConfigError, Document, load_yaml, validate

RECIPE_DIR = CONFIG_DIR / "recipes"
DEFAULT_RECIPE = "default"

STATE_TIMEOUTS = ("calibrating", "scanning", "reconstructing", "modeling", "registering",
                  "inspecting_leaf", "annotating")

_pos = {"type": "number", "exclusiveMinimum": 0}
_nonneg = {"type": "number", "minimum": 0}
_fraction = {"type": "number", "minimum": 0, "maximum": 1}


def _obj(props: dict, required=()) -> dict:
    return {"type": "object", "properties": props, "required": list(required),
            "additionalProperties": False}


SCHEMA = _obj({
    "name": {"type": "string", "minLength": 1, "pattern": r"^[A-Za-z0-9_.-]+$"},
    "description": {"type": "string"},
    "plant": {"type": "string", "minLength": 1},
    "seed": {"type": "integer", "minimum": 0},
    "scan": _obj({
        "stops": {"type": "integer", "minimum": 1, "maximum": 360},
        "eyes": {"type": ["string", "array"], "items": {"type": "string", "minLength": 1},
                 "minItems": 1, "uniqueItems": True},  # 'all' or eye names (checked below)
        "command_timeout_s": _pos,
    }),
    "calibration": _obj({
        "min_views_per_eye": {"type": "integer", "minimum": 1},
    }),
    "masking": _obj({
        "method": {"enum": ["lightbox", "sam2", "none"]},
    }),
    "reconstruction": _obj({
        "iterations": {"type": "integer", "minimum": 1},
        "downscale": {"type": "integer", "minimum": 1, "maximum": 16},
        "alpha_weight": _nonneg,
        "sh_degree": {"type": "integer", "minimum": 0, "maximum": 3},
        "init_gaussians": {"type": "integer", "minimum": 100},
        "backend": {"enum": ["auto", "cpu", "gsplat"]},
    }),
    "segmentation": _obj({
        "detector": {"enum": ["ours", "paper"]},  # leaf detection (paper: GARField-style rules)
        "measure": {"enum": ["surface", "paper"]},  # leaf size (paper: OBB + ellipse)
    }),
    "leaves": _obj({
        "select": {"enum": ["all", "ids", "none"]},
        "ids": {"type": "array", "items": {"type": "integer", "minimum": 0}, "uniqueItems": True},
        "min_length_m": _nonneg,
    }),
    "inspect": {"type": "boolean"},
    "primitive": {"enum": ["auto", "lift", "push", "paper"]},
    "coverage_threshold": _fraction,
    "max_leaf_turn_deg": {"type": "number", "minimum": 5, "maximum": 90},
    "retries": _obj({
        "max_attempts": {"type": "integer", "minimum": 1, "maximum": 100},
        "backoff_s": _nonneg,
        "backoff_factor": {"type": "number", "minimum": 1},
        "on_fault": {"enum": ["retry", "stop"]},
        "leaf_attempts": {"type": "integer", "minimum": 1, "maximum": 20},
    }),
    "timeouts_s": _obj({k: _pos for k in STATE_TIMEOUTS}),
    "speed_scale": {"type": "number", "exclusiveMinimum": 0, "maximum": 1},
}, required=["name"])

DEFAULTS = {
    "description": "",
    "plant": "pepper-1",
    "seed": 0,
    "scan": {"stops": 24, "eyes": "all", "command_timeout_s": 30.0},
    "calibration": {"min_views_per_eye": 4},
    "masking": {"method": "lightbox"},
    "reconstruction": {},  # each field not given: the trainer's own default (recorded by it)
    "segmentation": {"detector": "ours", "measure": "surface"},
    "leaves": {"select": "all", "ids": [], "min_length_m": 0.0},
    "inspect": True,
    "primitive": "auto",
    "coverage_threshold": 0.6,
    # the largest turn of a leaf about its hinge the inspection plans (its predicted resting
    # turn on the tool): the policy's own default (plans.inspection_policy.PolicySettings),
    # below most species' break angles; a brittle species needs less (croton breaks near 40°)
    "max_leaf_turn_deg": 55.0,
    "retries": {"max_attempts": 3, "backoff_s": 0.5, "backoff_factor": 2.0, "on_fault": "retry",
                "leaf_attempts": 2},
    "timeouts_s": {"calibrating": 900.0, "scanning": 900.0, "reconstructing": 3600.0,
                   "modeling": 900.0, "registering": 300.0, "inspecting_leaf": 300.0,
                   "annotating": 300.0},
    "speed_scale": 0.5,
}


def _merge(defaults: dict, given: dict) -> dict:
    out = copy.deepcopy(defaults)
    for k, v in given.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) \
            else copy.deepcopy(v)
    return out


def recipe_path(name_or_path: str | Path | None) -> Path:
    """A recipe file: a path as given, or a built-in name (``default``, ``ci``)."""
    if name_or_path is None:
        name_or_path = DEFAULT_RECIPE
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists() or len(p.parts) > 1:
        return p
    builtin = RECIPE_DIR / f"{p}.yaml"
    if not builtin.exists():
        known = ", ".join(sorted(q.stem for q in RECIPE_DIR.glob("*.yaml")))
        raise ConfigError(p, None, "", f"no recipe file {p!s} and no built-in recipe of that "
                                       f"name (built-in: {known})")
    return builtin


def _semantic_checks(doc: Document) -> None:
    """Rules JSON Schema cannot say plainly; each error still names line and field."""
    d = doc.data
    eyes = d.get("scan", {}).get("eyes", "all")
    if isinstance(eyes, str) and eyes != "all":
        raise ConfigError(doc.path, doc.line_of(("scan", "eyes")), "scan.eyes",
                          f"expected 'all' or a list of eye names, got {eyes!r}")
    leaves = d.get("leaves", {})
    if leaves.get("select") == "ids" and not leaves.get("ids"):
        path = ("leaves", "ids") if "ids" in leaves else ("leaves", "select")
        raise ConfigError(doc.path, doc.line_of(path), ".".join(path),
                          "select: ids needs a non-empty list of leaf ids in leaves.ids")
    if leaves.get("ids") and leaves.get("select", "all") != "ids":
        raise ConfigError(doc.path, doc.line_of(("leaves", "ids")), "leaves.ids",
                          "ids given but leaves.select is not 'ids'; set select: ids")


def load_recipe(path: str | Path | None = None, *, text: str | None = None) -> dict:
    """The validated recipe at ``path`` (a file or a built-in name), defaults filled in."""
    p = recipe_path(path) if text is None else Path(path or "<recipe>")
    doc = load_yaml(p, text)
    if not isinstance(doc.data, dict):
        got = type(doc.data).__name__
        raise ConfigError(p, doc.line_of(()), "",
                          f"a recipe is a mapping of fields (name, scan, ...), got {got}")
    validate(doc, SCHEMA)
    _semantic_checks(doc)
    recipe = _merge(DEFAULTS, doc.data)
    recipe["_source"] = str(p)
    return recipe


def check_against_station(recipe: dict, eye_names: list[str], source: str | None = None) -> None:
    """Refuse a recipe whose scan eyes the station does not have."""
    eyes = recipe["scan"]["eyes"]
    if eyes == "all":
        return
    missing = [e for e in eyes if e not in eye_names]
    if missing:
        src = source or recipe.get("_source", "<recipe>")
        line = None
        try:
            line = load_yaml(src).line_of(("scan", "eyes"))
        except ConfigError:
            pass
        raise ConfigError(src, line, "scan.eyes", f"eye {missing[0]!r} is not on this station "
                                                  f"(it has: {', '.join(eye_names)})")


def dump_recipe(recipe: dict) -> str:
    """The resolved recipe as YAML (what ``runs/<id>/recipe.yaml`` holds)."""
    body = {"name": recipe["name"]}
    body.update((k, v) for k, v in recipe.items() if not k.startswith("_"))
    return yaml.safe_dump(body, sort_keys=False, allow_unicode=True)


def summary(recipe: dict) -> str:
    s = recipe["scan"]
    eyes = "all eyes" if s["eyes"] == "all" else f"{len(s['eyes'])} eyes"
    leaves = recipe["leaves"]["select"]
    return (f"recipe {recipe['name']!r}: plant {recipe['plant']}, seed {recipe['seed']}, "
            f"{s['stops']} stops × {eyes}, masking {recipe['masking']['method']}, "
            f"{recipe['reconstruction'].get('iterations', 'default')} iterations, "
            f"leaves {leaves}, "
            f"inspect {'on' if recipe['inspect'] else 'off'} ({recipe['primitive']}), "
            f"coverage ≥ {recipe['coverage_threshold']:.2f}, "
            f"leaf turn ≤ {recipe['max_leaf_turn_deg']:g}°, "
            f"retries {recipe['retries']['max_attempts']} ({recipe['retries']['on_fault']})")
