"""Typed settings from TOML: any frozen dataclass of the project, from its defaults, a TOML file and
dotted overrides, checked field by field and then validated (its ``validate()``, if it has one).

Every field's type comes from its annotation (bool, int, float, str, tuples of them, nested
dataclasses); a field the dataclass does not have, or a value of the wrong type, raises
:class:`contract.errors.ConfigError` naming the dotted field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from contract.errors import ConfigError


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Check ``value`` from TOML against the annotation ``tp`` and convert it (lists to tuples)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"must be a table, got {type(value).__name__}")
        return _build(tp, value, path + ".")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, f"must be an array, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise ConfigError(path, f"must have {len(args)} entries, got {len(value)}")
            item_types = list(args)
        return tuple(_coerce(v, t, f"{path}[{i}]") for i, (v, t) in enumerate(zip(value, item_types)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"must be a number, got {value!r}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond the float range
            raise ConfigError(path, "must be a finite number, got an integer too large for a float") from None
        if not math.isfinite(number):
            raise ConfigError(path, f"must be a finite number, got {value!r}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"must be a string, got {value!r}")
        return value
    raise ConfigError(path, f"unsupported field type {tp!r}")  # a programming error in this module


def _build(cls: type, table: Mapping[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in table:
        if key not in names:
            raise ConfigError(prefix + key, f"unknown field; {cls.__name__} has {sorted(names)}")
    kwargs = {k: _coerce(v, hints[k], prefix + k) for k, v in table.items()}
    return cls(**kwargs)


def _as_table(obj: Any) -> dict[str, Any]:
    return {
        f.name: _as_table(getattr(obj, f.name)) if dataclasses.is_dataclass(getattr(obj, f.name)) else getattr(obj, f.name)
        for f in dataclasses.fields(obj)
    }


def _set_dotted(table: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = table
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            raise ConfigError(dotted, f"no section {part!r} to override")
        node = child
    if parts[-1] not in node:
        raise ConfigError(dotted, "unknown field; check the spelling against the profile")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``name=value`` with a TOML value (``level1.u_plus=0.01``, ``level1.axes=["roll"]``)."""
    if "=" not in text:
        raise ConfigError(text, "an override is written name=value")
    name, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except ValueError:  # TOMLDecodeError, or tomllib's own ValueError for an integer over 4300 digits
        value = raw  # a bare word, e.g. an unquoted string
    return name.strip(), value


def load_toml(cls: type, path: Path | str | None = None, overrides: Mapping[str, Any] | None = None) -> Any:
    """Any config dataclass of the project from defaults, a TOML file and dotted overrides, validated.

    Raises:
        ConfigError: naming the first field that is unknown, mistyped or out of range.
    """
    table = _as_table(cls())
    if path is not None:
        p = Path(path)
        try:
            loaded = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError("file", f"not found: {p}") from None
        except UnicodeDecodeError as exc:
            raise ConfigError("file", f"{p} is not UTF-8 text: {exc}") from None
        except ValueError as exc:  # TOMLDecodeError, or tomllib's own ValueError for an integer over 4300 digits
            raise ConfigError("file", f"{p} is not valid TOML: {exc}") from None
        _merge(table, loaded, "")
    for dotted, value in (overrides or {}).items():
        _set_dotted(table, dotted, value)
    config = _build(cls, table)
    validate = getattr(config, "validate", None)
    if validate is not None:
        validate()
    return config


def _merge(base: dict[str, Any], new: Mapping[str, Any], prefix: str) -> None:
    for key, value in new.items():
        if key not in base:
            raise ConfigError(prefix + key, "unknown field; check the spelling against the documented fields")
        if isinstance(base[key], dict):
            if not isinstance(value, Mapping):
                raise ConfigError(prefix + key, f"must be a table, got {value!r}")
            _merge(base[key], value, prefix + key + ".")
        else:
            base[key] = value
