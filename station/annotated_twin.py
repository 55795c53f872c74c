"""The annotated twin: ``twin.json`` with what the inspection did to every leaf, by leaf id.

``report/annotated_twin.json`` is the run's ``twin.json`` (same format, same components) with
an ``inspection`` object on every leaf: its outcome (inspected, short, skipped, contact, not
inspected) and the reason, the attempts with their before/after images, predicted and
achieved coverage and the plan's parameters π, and the plan file.  Its JSON Schema
(``annotated_twin.schema.json``, written beside it) is the twin's schema plus that object.
Paths are relative to the run directory.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

from station import leaf_files

OUTCOMES = ("inspected", "short", "skipped", "contact", "not_inspected")
_COV = {"type": ["number", "null"], "minimum": 0, "maximum": 1}

INSPECTION_SCHEMA = {
    "type": "object",
    "required": ["outcome", "attempts"],
    "properties": {
        "outcome": {"enum": list(OUTCOMES)},
        "reason": {"type": ["string", "null"]},
        "plan": {"type": ["string", "null"], "description": "plan.json: the leaf's loop state"},
        "predicted_coverage": _COV,
        "achieved_coverage": _COV,
        "threshold": {"type": ["number", "null"]},
        "attempts": {"type": "array", "items": {
            "type": "object",
            "required": ["attempt", "predicted", "achieved", "images"],
            "properties": {
                "attempt": {"type": "integer", "minimum": 1},
                "predicted": _COV,
                "achieved": _COV,
                "images": {"type": "object", "additionalProperties": {"type": "string"},
                           "description": "role (before, after, …) → image path"},
                "params": {"type": "object", "description": "π = (θ, primitive, d, φ, "
                                                            "approach) as the plan gave it"},
            },
        }},
    },
}


def schema() -> dict:
    from reconstruction.twin.schema import TWIN_SCHEMA

    s = copy.deepcopy(TWIN_SCHEMA)
    s["$id"] = "https://botany-bot/schemas/annotated_twin.schema.json"
    s["title"] = "Botany-Bot digital twin, annotated with the leaf inspection"
    s["$defs"]["inspection"] = INSPECTION_SCHEMA
    s["$defs"]["component"]["properties"]["inspection"] = {"$ref": "#/$defs/inspection"}
    return s


def annotation(run_dir: Path, leaf_id: int, done: dict | None,
               threshold: float | None = None) -> dict:
    """The ``inspection`` object of one leaf from its files and its journal ``leaf_done``."""
    d = leaf_files.leaf_dir(run_dir, leaf_id)
    tried = leaf_files.attempts(run_dir, leaf_id)
    rel = Path(leaf_files.INSPECTION) / str(leaf_id)
    attempts = []
    for a in tried:
        entry = dict(a)
        entry["images"] = {k: str(rel / v) for k, v in a.get("images", {}).items()}
        attempts.append(entry)
    outcome = (done or {}).get("status", "not_inspected")
    return {
        "outcome": outcome,
        "reason": (done or {}).get("reason"),
        "plan": str(rel / "plan.json") if (d / "plan.json").exists() else None,
        "predicted_coverage": attempts[-1]["predicted"] if attempts else None,
        "achieved_coverage": attempts[-1]["achieved"] if attempts else None,
        "threshold": threshold,
        "attempts": attempts,
    }


def annotate_twin(run_dir: Path, twin_json: Path, leaves_done: dict,
                  threshold: float | None = None) -> dict:
    """The twin document with every leaf annotated (leaves_done: the journal's, by id)."""
    from reconstruction.twin.model import LEAF_CLASSES

    doc = json.loads(Path(twin_json).read_text())
    for c in doc["components"]:
        if c.get("class") in LEAF_CLASSES:
            c["inspection"] = annotation(run_dir, c["id"], leaves_done.get(str(c["id"])),
                                         threshold)
    doc.setdefault("notes", []).append("annotated with the leaf inspection of run "
                                       f"{Path(run_dir).name} (component.inspection)")
    return doc
