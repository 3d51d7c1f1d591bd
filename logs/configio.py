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
from typing import Any, Callable

__all__ = ["to_dict", "from_dict", "merge", "convert", "type_name", "REDACTED"]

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


def type_name(tp: Any) -> str:
    """A field type in words, for error messages: ``an integer``, ``one of 'a', 'b'``..."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is tuple:
        return "an array"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false", bytes: "bytes"}.get(
        tp, getattr(tp, "__name__", str(tp)))


def convert(tp: Any, value: Any, key: str, *, table: Callable[[type, dict, str], Any], nulls: bool = True,
            error: type[ValueError] = ValueError) -> Any:
    """``value`` (parsed JSON or TOML) as field type ``tp``; ``error`` naming ``key`` if it is not one.

    The one type-driven mapping behind both the flight record (:func:`from_dict`) and the config
    file (:func:`companion.config_file.build`): ``table(cls, value, key)`` builds a nested
    dataclass (each front end has its own rules for tables); ``nulls`` accepts None for
    ``X | None`` (JSON has null, TOML does not: there the key is left out for the default).
    """
    def fail(what: str) -> ValueError:
        return error(f"{key} must be {what}, got {value!r}")

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if nulls and value is None and type(None) in args:
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return convert(a, value, key, table=table, nulls=nulls, error=error)
            except ValueError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise fail(type_name(tp))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise error(f"{key} must be a table ([{key}]), got {value!r}")
        return table(tp, value, key)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise fail(type_name(tp)) from None
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise fail("an array")
        args = typing.get_args(tp)
        sub = dict(table=table, nulls=nulls, error=error)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, f"{key}[{i}]", **sub) for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise error(f"{key} must be an array of {len(args)} values, got {len(value)}")
        return tuple(convert(a, v, f"{key}[{i}]", **sub) for i, (a, v) in enumerate(zip(args, value))) if args else tuple(value)
    if origin is list or tp is list:
        if not isinstance(value, list):
            raise fail("an array")
        return value
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise fail("a table")
        return value
    if tp is bytes:
        if value == REDACTED:
            raise error(f"{key}: a secret was not recorded; give it again")
        if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v < 256 for v in value):
            raise fail("bytes (an array of 0-255)")
        return bytes(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise fail("true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail("an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail("a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise fail("a path string")
        return Path(value)
    if tp is Any:
        return value
    raise error(f"{key} cannot be set (type {type_name(tp)})")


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
    def table(tp: type, value: dict, key: str) -> Any:
        return from_dict(tp, value, strict=strict, where=key)

    kw = {k: convert(hints[k], v, f"{where}.{k}", table=table) for k, v in data.items() if k in names}
    return cls(**kw)


def merge(base: dict, override: dict) -> dict:
    """``override`` laid over ``base`` table by table (a partial config file over a recorded one)."""
    out = dict(base)
    for k, v in override.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
