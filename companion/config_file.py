"""``--config FILE.toml``: TOML tables mapped onto the nested frozen config dataclasses.

The mapping is generic, driven by each dataclass's field types (``typing.get_type_hints``): a
field whose type is a dataclass takes a TOML table and recurses, so a sub-config added to
:class:`tracking.pipeline.PipelineConfig` (or anywhere else) is configurable without touching
this module. Scalars are checked against the field's type (an int is accepted for a float, a
bool never for a number), arrays become tuples, strings become enums, ``X | None`` takes X
(TOML has no null: leave the key out for the default). Keys absent from the file keep the
dataclass default. Every problem — TOML syntax, an unknown key, a wrong type, a value the
dataclass's own validation refuses, a missing required key — is one :class:`ConfigError`
naming the file and the dotted key.

Bytes have no TOML form; :class:`companion.mavlink.SigningConfig` is given as a table with
``passphrase`` or ``key_file`` (and optionally ``accept_unsigned_telemetry``).
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Mapping

__all__ = ["ConfigError", "load_toml", "build", "load_config"]


class ConfigError(ValueError):
    """A config file problem; ``str()`` is one line naming the file and key."""


_MISSING = object()


def load_toml(path: Path | str) -> dict[str, Any]:
    """Parse a TOML file; ConfigError for a missing file or bad syntax (with the line)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config {str(p)!r}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"config {str(p)!r}: is a directory") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config {str(p)!r}: not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config {str(p)!r}: not valid TOML: not UTF-8 text") from None


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is tuple:
        return "an array"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false", bytes: "bytes"}.get(tp, getattr(tp, "__name__", str(tp)))


def _convert(tp: Any, value: Any, key: str) -> Any:
    """``value`` as parsed from TOML, converted to field type ``tp``; ConfigError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        errors = []
        for a in options:
            try:
                return _convert(a, value, key)
            except ConfigError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} must be a table ([{key}]), got {value!r}")
        return build(tp, value, key)  # type: ignore[arg-type]
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{key} must be an array, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"{key} must be an array of {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value))) if args else tuple(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a path string, got {value!r}")
        return Path(value)
    raise ConfigError(f"{key} cannot be set from a config file (type {_type_name(tp)})")


def _signing(cls: type, data: Mapping[str, Any], where: str) -> Any:
    unknown = set(data) - {"passphrase", "key_file", "accept_unsigned_telemetry"}
    if unknown:
        raise ConfigError(f"unknown key {where}.{sorted(unknown)[0]} (allowed: passphrase, key_file, accept_unsigned_telemetry)")
    if ("passphrase" in data) == ("key_file" in data):
        raise ConfigError(f"{where} needs exactly one of passphrase or key_file")
    accept = _convert(bool, data.get("accept_unsigned_telemetry", True), f"{where}.accept_unsigned_telemetry")
    try:
        if "passphrase" in data:
            return cls.from_passphrase(_convert(str, data["passphrase"], f"{where}.passphrase"), accept_unsigned_telemetry=accept)
        return cls.from_file(_convert(str, data["key_file"], f"{where}.key_file"), accept_unsigned_telemetry=accept)
    except (ValueError, OSError) as e:
        raise ConfigError(f"{where}: {e}") from None


def _special(cls: type):
    from companion.mavlink import SigningConfig

    return {SigningConfig: _signing}.get(cls)


def build(cls: type, data: Mapping[str, Any], where: str = "", overrides: Mapping[str, Any] | None = None) -> Any:
    """An instance of dataclass ``cls`` from a TOML table (``where``: its dotted key, for errors).

    ``overrides`` are already-typed values for top-level fields (the command line), applied
    over the file's before the dataclass validates the whole.
    """
    special = _special(cls)
    if special is not None:
        return special(cls, data, where)
    prefix = f"{where}." if where else ""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            near = ", ".join(sorted(fields))
            raise ConfigError(f"unknown key {prefix}{k} (allowed{' in [' + where + ']' if where else ''}: {near})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if overrides and name in overrides:
            kwargs[name] = overrides[name]
        elif name in data:
            kwargs[name] = _convert(hints[name], data[name], prefix + name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
            raise ConfigError(f"missing key {prefix}{name} ({_type_name(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{where}: {e}" if where else str(e)) from None


def load_config(cls: type, path: Path | str, overrides: Mapping[str, Any] | None = None) -> Any:
    """``cls`` from a TOML file plus command-line ``overrides``; ConfigError naming file and key."""
    data = load_toml(path)
    try:
        return build(cls, data, "", overrides)
    except ConfigError as e:
        raise ConfigError(f"config {str(path)!r}: {e}") from None
