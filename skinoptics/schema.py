"""One validation layer for the data files: phantoms, lesion types, populations and trial specs (TOML / JSON).

The *shape* of a file (its keys, which are required, their types, numeric ranges and choices) is a JSON Schema
(draft-07 keywords) checked by `fastjsonschema <https://horejsek.github.io/python-fastjsonschema/>`_, which compiles
each schema once to Python code; the loaders keep the checks
that need code (cross-field rules, physics, file references). Every failure is one
:class:`~skinoptics.errors.ValidationError` naming the file (``source``), the dotted key (``layers[2].melanin``),
the value and the allowed range in words.

Schemas are written with the builders below so that each carries its own words::

    check(raw, table({"n": number(1, 3), "kind": choice("a", "b")}, required=("n",)), source="x.toml")

``fastjsonschema`` is imported when a file is checked, not when :mod:`skinoptics` is imported (about 80 ms; the
``jsonschema`` package was measured at 450-700 ms to import, which every command reading a phantom would pay).
"""

from __future__ import annotations

import json

from .errors import ValidationError

__all__ = ["check", "number", "integer", "choice", "boolean", "text", "table", "array", "allowed_text"]


def number(lo=None, hi=None, *, unit: str = "", lo_open: bool = False, hi_open: bool = False) -> dict:
    """A number in ``[lo, hi]`` (open ends with ``lo_open`` / ``hi_open``; None: unbounded) [``unit``]."""
    s: dict = {"type": "number"}
    if lo is not None:
        s["exclusiveMinimum" if lo_open else "minimum"] = lo
    if hi is not None:
        s["exclusiveMaximum" if hi_open else "maximum"] = hi
    left = ("(" if lo_open or lo is None else "[") + ("-inf" if lo is None else f"{lo:g}")
    right = ("inf" if hi is None else f"{hi:g}") + (")" if hi_open or hi is None else "]")
    s["description"] = f"{left}, {right}" + (f" {unit}" if unit else "")
    return s


def integer(lo=None, hi=None, *, unit: str = "") -> dict:
    """An integer in ``[lo, hi]``."""
    s = number(lo, hi, unit=unit)
    s["type"] = "integer"
    s["description"] = "an integer in " + s["description"]
    return s


def choice(*values) -> dict:
    """One of ``values``."""
    return {"enum": list(values), "description": "one of " + ", ".join(repr(v) for v in values)}


def boolean() -> dict:
    return {"type": "boolean", "description": "true or false"}


def text(description: str = "a string") -> dict:
    return {"type": "string", "description": description}


def array(items: dict | None = None, *, min_items: int | None = None, max_items: int | None = None, description=None):
    """A list of ``items`` (each checked; its errors name ``key[i]``)."""
    s: dict = {"type": "array"}
    if items is not None:
        s["items"] = items
    if min_items is not None:
        s["minItems"] = min_items
    if max_items is not None:
        s["maxItems"] = max_items
    s["description"] = description or "a list" + (
        f" of {items['description']}" if items and "description" in items else ""
    )
    return s


def table(properties: dict, *, required=(), extra: bool = False, description: str | None = None) -> dict:
    """A TOML table / JSON object with these keys (``extra``: other keys allowed too)."""
    s = {"type": "object", "properties": dict(properties), "description": description or "a table"}
    if required:
        s["required"] = list(required)
    if not extra:
        s["additionalProperties"] = False
    return s


def allowed_text(schema: dict) -> str:
    """What a (sub)schema allows, in words."""
    if "description" in schema:
        return schema["description"]
    return str(schema.get("type", "any value"))


def _dotted(prefix: str, data, path) -> str:
    """``prefix`` + the dotted key of ``path`` in ``data`` (list positions as ``[i]``)."""
    out, node = prefix, data
    for p in path:
        if isinstance(node, list):
            out, node = f"{out}[{p}]", node[int(p)]
        else:
            out = f"{out}.{p}" if out else str(p)
            node = node.get(p) if isinstance(node, dict) else None
    return out


_COMPILED: dict[str, object] = {}


def _validator(schema: dict):
    """The compiled validator of a schema (compiled once per distinct schema, keyed by its canonical JSON)."""
    key = json.dumps(schema, sort_keys=True)
    if key not in _COMPILED:
        import fastjsonschema

        _COMPILED[key] = fastjsonschema.compile(schema)
    return _COMPILED[key]


def check(data, schema: dict, *, source: str, prefix: str = "") -> None:
    """Check ``data`` against ``schema``; raise a :class:`ValidationError` for the first problem found (tables are
    checked key by key in the schema's order: type, required keys, each key, unknown keys; ``source``: the file;
    ``prefix``: the dotted key of ``data`` inside it)."""
    from fastjsonschema import JsonSchemaValueException

    try:
        _validator(schema)(data)
    except JsonSchemaValueException as e:
        key = _dotted(prefix, data, e.path[1:])  # path[0] is "data"
        sub = e.definition if isinstance(e.definition, dict) else {}
        if e.rule == "additionalProperties" and isinstance(e.value, dict):
            known = sorted(sub.get("properties", {}))
            extra = sorted(k for k in e.value if k not in known)[0]
            raise ValidationError(
                _dotted(key, e.value, [extra]), e.value[extra], "a known key: " + ", ".join(known), source=source
            ) from None
        if e.rule == "required" and isinstance(e.value, dict):
            missing = next(k for k in sub.get("required", ()) if k not in e.value)
            allowed = allowed_text(sub.get("properties", {}).get(missing, {}))
            raise ValidationError(
                _dotted(key, e.value, [missing]), None, allowed, source=source, hint="missing key"
            ) from None
        raise ValidationError(key or "<file>", e.value, allowed_text(sub), source=source) from None
