"""The shape of the ``vmj`` provenance metadata, checked in one place.

Re-exported by :mod:`vmj.data.io`.  A file's provenance is a JSON object::

    {"vmj_version": str, "schema_version": int,
     "steps": [{"step": str, "command": [str, ...],
                "inputs": {NAME: {"path": str, "hash": str,
                                  "provenance": <a provenance, or {}>, ...}, ...},
                "options": {...}, "scene": {...}, ...}, ...]}

Every key may be absent (``{}`` is a file with nothing recorded) and other keys are
free, but a key that is present has its type: never ``null``, never an array where an
object is expected.  Readers take absent keys with ``.get``.  :func:`parse_provenance`
says what is wrong with a value (an array where an object is expected, a null field,
a wrong type) in one line, or accepts it; it never raises on bad data.
"""

from __future__ import annotations

import json
from typing import Any

__all__ = ["check_provenance", "parse_provenance"]

#: the keys of a provenance object and their JSON types
_TOP = {"vmj_version": str, "schema_version": int, "steps": list}
#: the keys of a step and their types
_STEP = {"step": str, "command": list, "inputs": dict, "options": dict, "scene": dict}

_JSON_NAMES = {dict: "an object", list: "an array", str: "a string", int: "an integer"}


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, float):
        return "a number"
    for typ, name in _JSON_NAMES.items():
        if isinstance(value, typ):
            return name
    return type(value).__name__


def _has_type(value: Any, typ: type) -> bool:
    return isinstance(value, typ) and not (typ is int and isinstance(value, bool))


def _field(obj: dict[str, Any], key: str, typ: type, where: str) -> str | None:
    if key not in obj:
        return None
    if not _has_type(obj[key], typ):
        return f"{where}{key} is {_kind(obj[key])}, expected {_JSON_NAMES[typ]}"
    return None


def _check_step(step: Any, where: str) -> str | None:
    if not isinstance(step, dict):
        return f"{where} is {_kind(step)}, expected an object"
    for key, typ in _STEP.items():
        problem = _field(step, key, typ, f"{where}.")
        if problem:
            return problem
    if not all(isinstance(arg, str) for arg in step.get("command", [])):
        return f"{where}.command is not an array of strings"
    for name, item in step.get("inputs", {}).items():
        at = f"{where}.inputs.{name}"
        if not isinstance(item, dict):
            return f"{at} is {_kind(item)}, expected an object"
        if "provenance" in item:
            nested = item["provenance"]
            if not isinstance(nested, dict):
                return f"{at}.provenance is {_kind(nested)}, expected an object"
            problem = check_provenance(nested, f"{at}.provenance.")
            if problem:
                return problem
    return None


def check_provenance(obj: Any, where: str = "") -> str | None:
    """What is wrong with the provenance ``obj`` (one phrase), or None when it is valid."""
    if not isinstance(obj, dict):
        return f"{where.rstrip('.') or 'it'} is {_kind(obj)}, expected an object"
    for key, typ in _TOP.items():
        problem = _field(obj, key, typ, where)
        if problem:
            return problem
    for i, step in enumerate(obj.get("steps", [])):
        problem = _check_step(step, f"{where}steps[{i}]")
        if problem:
            return problem
    return None


def parse_provenance(raw: bytes | None) -> tuple[dict[str, Any], str | None]:
    """``(provenance, problem)`` of a ``vmj`` metadata value.

    No value gives ``({}, None)`` (a file vmj did not write); a valid one
    ``(value, None)``; invalid JSON or a value of the wrong shape gives ``({}, what is
    wrong)``.
    """
    if raw is None:
        return {}, None
    try:
        value = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}, "the 'vmj' metadata is not valid JSON"
    problem = check_provenance(value)
    if problem is not None:
        return {}, f"the 'vmj' metadata is malformed: {problem}"
    return value, None
