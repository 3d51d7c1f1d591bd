"""``--config FILE.toml``: TOML tables mapped onto the nested frozen config dataclasses.

The mapping is generic, driven by each dataclass's field types (``typing.get_type_hints``;
the type rules are :func:`logs.configio.convert`, shared with the flight record's config): a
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
import tomllib
import typing
from pathlib import Path
from typing import Any, Mapping

from logs.configio import convert, type_name

__all__ = ["ConfigError", "load_toml", "build", "load_config"]


class ConfigError(ValueError):
    """A config file problem; ``str()`` is one line naming the file and key."""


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


def _convert(tp: Any, value: Any, key: str) -> Any:
    """``value`` as parsed from TOML, converted to field type ``tp``; ConfigError naming ``key``."""
    return convert(tp, value, key, table=lambda cls, data, where: build(cls, data, where), nulls=False, error=ConfigError)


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
            raise ConfigError(f"missing key {prefix}{name} ({type_name(hints[name])})")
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
