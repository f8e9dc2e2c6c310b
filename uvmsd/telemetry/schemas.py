"""The JSON Schemas of the telemetry topics (shipped in ``uvmsd/schemas/``) and a small validator.

The validator covers the JSON Schema subset the shipped schemas use: ``type`` (one or a list),
``properties``, ``required``, ``additionalProperties: false``, ``items``, ``minItems``,
``maxItems``, ``minLength``, ``maxLength``, ``enum``, ``minimum``, ``maximum`` and local ``$ref``
(``#/$defs/NAME``). As in JSON Schema, ``true``/``false`` are not numbers. It is used on the
command path (in the publisher process) and by the tests; it does not pull in ``jsonschema``.
"""

from __future__ import annotations

import functools
import json
import math
from importlib import resources
from typing import Any

# topic -> schema file (without .json); MCAP channels use the same schemas
TOPIC_SCHEMAS = {
    "state": "state",
    "timing": "timing",
    "status": "status",
    "events": "event",
    "cmd/target": "cmd_target",
    "cmd/mode": "cmd_mode",
}

_TYPES: dict[str, Any] = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
}


@functools.cache
def schema_text(name: str) -> str:
    """The text of the shipped schema ``uvmsd/schemas/<name>.json``."""
    return resources.files("uvmsd").joinpath("schemas", f"{name}.json").read_text("utf-8")


@functools.cache
def load_schema(name: str) -> dict[str, Any]:
    """The shipped schema ``uvmsd/schemas/<name>.json``, parsed."""
    return json.loads(schema_text(name))


def errors(instance: Any, schema: dict[str, Any]) -> list[str]:
    """Every violation of ``schema`` by ``instance``, as ``path: message`` lines (empty = valid)."""
    out: list[str] = []
    _check(instance, schema, schema, "$", out)
    return out


def _short(v: Any, limit: int = 40) -> str:
    """``repr(v)`` cut to ``limit`` characters (a problem line stays one short line)."""
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check(v: Any, s: dict[str, Any], root: dict[str, Any], path: str, out: list[str]) -> None:
    ref = s.get("$ref")
    if ref is not None:
        if not ref.startswith("#/$defs/"):
            raise ValueError(f"unsupported $ref {ref!r}")
        _check(v, root["$defs"][ref[len("#/$defs/") :]], root, path, out)
    types = s.get("type")
    if types is not None:
        names = [types] if isinstance(types, str) else types
        if not any(_TYPES[t](v) for t in names):
            out.append(f"{path}: expected {' or '.join(names)}, found {type(v).__name__}")
            return
    if "enum" in s and v not in s["enum"]:
        out.append(f"{path}: expected one of {s['enum']}, found {_short(v)}")
    if _TYPES["number"](v):
        if "minimum" in s and not v >= s["minimum"]:
            out.append(f"{path}: expected >= {s['minimum']}, found {v}")
        if "maximum" in s and not v <= s["maximum"]:
            out.append(f"{path}: expected <= {s['maximum']}, found {v}")
        if isinstance(v, float) and not math.isfinite(v):
            out.append(f"{path}: expected a finite number, found {v}")
    if isinstance(v, str) and len(v) < s.get("minLength", 0):
        out.append(f"{path}: expected at least {s['minLength']} characters")
    if isinstance(v, str) and len(v) > s.get("maxLength", math.inf):
        out.append(f"{path}: expected at most {s['maxLength']} characters, found {len(v)}")
    if isinstance(v, list):
        if len(v) < s.get("minItems", 0) or len(v) > s.get("maxItems", math.inf):
            bounds = f"{s.get('minItems', 0)}..{s.get('maxItems', 'any')}"
            out.append(f"{path}: expected {bounds} items, found {len(v)}")
        items = s.get("items")
        if items is not None:
            for i, item in enumerate(v):
                _check(item, items, root, f"{path}[{i}]", out)
    if isinstance(v, dict):
        props = s.get("properties", {})
        for key in s.get("required", ()):
            if key not in v:
                out.append(f"{path}: missing required key {key!r}")
        for key, item in v.items():
            if key in props:
                _check(item, props[key], root, f"{path}.{key}", out)
            elif s.get("additionalProperties", True) is False:
                out.append(f"{path}: unexpected key {_short(key)}")
