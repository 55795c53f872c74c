"""YAML files validated against a JSON Schema, with errors that name file, line and field.

Station files and recipes are data; a person edits them by hand.  When one is wrong the
message must say where (``recipe.yaml:14``), which field (``scan.stops``) and what was
expected, so this loader keeps every node's line while it builds plain Python objects.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jsonschema
import yaml


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names file, line and field."""

    def __init__(self, path: str | Path, line: int | None, field: str, problem: str):
        where = f"{path}:{line}" if line else str(path)
        super().__init__(f"{where}: {field or '(top level)'}: {problem}")
        self.path, self.line, self.field, self.problem = str(path), line, field, problem


@dataclass
class Document:
    path: Path
    data: object
    lines: dict[tuple, int]  # field path → 1-based line of its value

    def line_of(self, path: tuple) -> int | None:
        while path and path not in self.lines:
            path = path[:-1]
        return self.lines.get(path)


def _construct(node, path: tuple, lines: dict, src: Path):
    lines[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        out = {}
        for k_node, v_node in node.value:
            key = _scalar(k_node)
            if key in out:
                raise ConfigError(
                    src,
                    k_node.start_mark.line + 1,
                    _dotted(path + (key,)),
                    "appears twice in the same mapping",
                )
            out[key] = _construct(v_node, path + (key,), lines, src)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_construct(v, path + (i,), lines, src) for i, v in enumerate(node.value)]
    return _scalar(node)


def _scalar(node):
    """The Python value of one scalar node, resolved as safe_load would resolve it."""
    return yaml.safe_load(yaml.serialize(node))


def _dotted(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def load_yaml(path: str | Path, text: str | None = None) -> Document:
    """Parse a YAML file into plain objects, remembering each field's line."""
    path = Path(path)
    if text is None:
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ConfigError(path, None, "", "file not found") from None
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(path, None, "", f"cannot read: {e}") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise ConfigError(
            path, mark.line + 1 if mark else None, "", f"not valid YAML: {getattr(e, 'problem', e)}"
        ) from None
    if node is None:
        raise ConfigError(path, None, "", "the file is empty")
    lines: dict[tuple, int] = {}
    return Document(path, _construct(node, (), lines, path), lines)


def validate(doc: Document, schema: dict) -> None:
    """Raise :class:`ConfigError` for the first (deepest, then earliest) schema violation."""
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(
        validator.iter_errors(doc.data),
        key=lambda e: (doc.line_of(tuple(e.absolute_path)) or 0, -len(e.absolute_path)),
    )
    if not errors:
        return
    err = errors[0]
    best = jsonschema.exceptions.best_match([err])
    path = tuple(best.absolute_path)
    raise ConfigError(doc.path, doc.line_of(path), _dotted(path), _explain(best))


def _explain(err: jsonschema.ValidationError) -> str:
    v = err.validator
    if v == "required":
        missing = [r for r in err.validator_value if r not in (err.instance or {})]
        return f"missing required field {missing[0]!r}" if missing else err.message
    if v == "additionalProperties":
        extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
        known = ", ".join(sorted(err.schema.get("properties", {})))
        return f"unknown field {extra[0]!r} (expected one of: {known})" if extra else err.message
    if v == "type":
        return f"expected {err.validator_value}, got {type(err.instance).__name__} {err.instance!r}"
    if v == "enum":
        return f"expected one of {err.validator_value}, got {err.instance!r}"
    if v in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"):
        return f"{err.instance!r} is out of range ({v} {err.validator_value})"
    if v in ("minItems", "maxItems"):
        return f"expected {v} {err.validator_value} items, got {len(err.instance)}"
    return err.message


def load_validated(path: str | Path, schema: dict, text: str | None = None) -> Document:
    doc = load_yaml(path, text)
    validate(doc, schema)
    return doc
