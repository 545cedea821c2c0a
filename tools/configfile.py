"""Configuration files: TOML into validated, frozen dataclasses, and back.

Loading is strict: an unknown key, a wrong type or an out-of-range value is a
:class:`ConfigError` whose message names the key (``filter.gate_probability: ...``). Reading is
:mod:`tomllib`'s, writing ``tomli_w``'s; this module only maps tables onto dataclass fields.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

import tomli_w


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names the key."""


def check(condition: bool, key: str, message: str) -> None:
    if not condition:
        raise ConfigError(f"{key}: {message}")


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Check a TOML value against a dataclass field's annotation (after ``from __future__``)."""
    hint = annotation
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        # a list is for the union's tuple, a scalar for its first other member
        listed = [a for a in options if typing.get_origin(a) is tuple]
        others = [a for a in options if typing.get_origin(a) is not tuple]
        chosen = listed if isinstance(value, list | tuple) and listed else others or options
        return _coerce(value, chosen[0], key)
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[T, ...]
            args = (args[0],) * len(value)
        elif len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]")
                     for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def settable_fields(cls: type) -> dict[str, Any]:
    """The fields of ``cls`` a file can set (scalars, strings, tuples, nested dataclasses) and
    their resolved annotations; others (arrays, objects) are the library's business."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) or _plain(hint):
            out[f.name] = hint
    return out


def _plain(hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return all(_plain(a) for a in typing.get_args(hint) if a is not type(None))
    if origin in (typing.Literal, tuple):
        return True
    return hint in (float, int, bool, str)


def build(cls: type, data: dict[str, Any], key: str) -> Any:
    """Instantiate ``cls`` from a (parsed TOML) table, checking every key and value."""
    fields = settable_fields(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"[{key}]" if key else "the top level"
        raise ConfigError(f"unknown key(s) {', '.join(map(repr, unknown))} in {where}; known: "
                          f"{', '.join(fields)}")
    kwargs = {}
    for name, value in data.items():
        sub = f"{key}.{name}" if key else name
        hint = fields[name]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ConfigError(f"{sub}: expected a table [{sub}]")
            kwargs[name] = build(hint, value, sub)
        else:
            kwargs[name] = _coerce(value, hint, sub)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{key or 'config'}: {exc}") from exc


def load_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Parse a TOML file (:mod:`tomllib`) with errors that name the file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a {what} file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def as_table(obj: Any) -> dict[str, Any]:
    """A dataclass instance as a TOML table of its settable fields (``None`` left out: TOML has
    no null, and a missing key means the default)."""
    out: dict[str, Any] = {}
    for name in settable_fields(type(obj)):
        value = getattr(obj, name)
        if value is None:
            continue
        if dataclasses.is_dataclass(value):
            out[name] = as_table(value)
        elif isinstance(value, tuple):
            out[name] = [list(v) if isinstance(v, tuple) else v for v in value]
        else:
            out[name] = value
    return out


def dump_toml(obj: Any) -> str:
    """``obj`` (a dataclass) as TOML text that :func:`build` reads back to an equal object."""
    return tomli_w.dumps(as_table(obj))
