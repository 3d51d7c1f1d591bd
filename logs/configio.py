"""Frozen dataclass configs to plain dicts and back, driven by the field types alone.

The flight record stores the configuration it ran with, and replay rebuilds it; configs grow
(new stages add sub-configs), so nothing here lists fields: :func:`to_dict` walks
``dataclasses.fields`` and :func:`from_dict` reads each field's annotation (nested dataclasses,
enums, tuples, ``X | None``, scalars). Keys a newer record has and this code lacks are an
error naming the key, unless ``strict=False`` (replaying an old record on new code leaves new
fields at their defaults either way). Secrets (``bytes`` fields such as a signing key) are never
written out. Rebuilding goes through each class's constructor, so validation still applies.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from pathlib import Path
from typing import Any

__all__ = ["to_dict", "from_dict", "merge", "REDACTED"]

REDACTED = "<redacted>"


def to_dict(obj: Any) -> Any:
    """A dataclass (recursively) as JSON-ready values: dicts, lists, numbers, strings, None."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return to_dict(obj.value)
    if isinstance(obj, (bytes, bytearray)):
        return REDACTED
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if hasattr(obj, "item"):  # numpy scalars
        return obj.item()
    raise TypeError(f"cannot serialise {type(obj).__name__} {obj!r}")


def _convert(tp: Any, value: Any, where: str, strict: bool) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where, strict)
            except (TypeError, ValueError) as e:
                errors.append(str(e))
        raise ValueError(f"{where}: {value!r} fits none of {tp}: {'; '.join(errors)}")
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected a table of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, strict=strict, where=where)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return tp(value)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]", strict) for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]", strict) for i, (a, v) in enumerate(zip(args, value)))
    if origin in (list, dict) or tp in (list, dict):
        return value
    if tp is bytes:
        if value == REDACTED:
            raise ValueError(f"{where}: a secret was not recorded; give it again")
        return bytes(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected a whole number, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected text, got {value!r}")
        return value
    if tp is Path:
        return Path(value)
    return value  # Any or an unannotated field: as recorded


def from_dict(cls: type, data: dict, *, strict: bool = True, where: str | None = None) -> Any:
    """Build ``cls`` from :func:`to_dict` output; missing keys keep their defaults.

    Raises ValueError naming the dotted field for an unknown key (when ``strict``) or a value of
    the wrong type; the class's own validation errors pass through.
    """
    where = where or cls.__name__
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = set(data) - names
    if unknown and strict:
        raise ValueError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    kw = {k: _convert(hints[k], v, f"{where}.{k}", strict) for k, v in data.items() if k in names}
    return cls(**kw)


def merge(base: dict, override: dict) -> dict:
    """``override`` laid over ``base`` table by table (a partial config file over a recorded one)."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
