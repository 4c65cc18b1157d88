"""Typed settings from TOML: the one loader of every frozen settings dataclass of the project.

A settings class is a frozen dataclass whose fields are bool, int, float, str, tuples of them,
``X | None``, ``dict[str, Any]`` (a free table, checked by whoever reads it), nested settings classes
and tuples of them. It may have a ``validate()`` that checks *its own* fields and their relations
and raises :class:`contract.errors.ConfigError` naming the field relative to itself
(``"bandwidth_hz"``, never ``"velocity_loop.bandwidth_hz"``).

This module does the rest, once for every class:

* :func:`read_toml` reads a file (the file's errors worded here only);
* :func:`load_toml` takes the defaults, a file's tables and dotted overrides; :func:`build` takes a
  table alone (for classes with required fields, such as a scenario);
* each value is checked against its annotation and converted (arrays to tuples, integers to floats);
  an unknown, missing or mistyped field raises naming its dotted path;
* :func:`validate_settings` then validates the tree, nested tables first, each one's error put
  under its field's name (:func:`section`), so that nobody prefixes a field name by hand;
* :func:`field_type` and :func:`get_field` resolve a dotted name on a class or a value, the way the
  overrides are resolved.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from contract.errors import ConfigError, dotted


# --- reading --------------------------------------------------------------------------------------------


def read_toml(path: Path | str) -> dict[str, Any]:
    """The TOML document at ``path``.

    Raises:
        ConfigError: on field ``file``: not found, not UTF-8 text, or not valid TOML.
    """
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError("file", f"not found: {p}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError("file", f"{p} is not UTF-8 text: {exc}") from None
    except ValueError as exc:  # TOMLDecodeError, or tomllib's own ValueError for an integer over 4300 digits
        raise ConfigError("file", f"{p} is not valid TOML: {exc}") from None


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


# --- loading --------------------------------------------------------------------------------------------


def load_toml(cls: type, path: Path | str | None = None, overrides: Mapping[str, Any] | None = None) -> Any:
    """A settings class (one whose every field has a default) from its defaults, a TOML file and dotted
    overrides (``{"level1.u_plus": 0.01}``), checked and validated.

    Raises:
        ConfigError: naming the first field that is unknown, mistyped or out of range, or ``file``.
    """
    table = _as_table(cls())
    if path is not None:
        _merge(table, read_toml(path), cls, "")
    for name, value in (overrides or {}).items():
        _set_dotted(table, cls, name, value)
    return build(cls, table)


def build(cls: type, table: Mapping[str, Any]) -> Any:
    """A settings class from a table (a TOML document): the fields it leaves out take their defaults,
    every value is checked against its annotation, and the result is validated.

    Raises:
        ConfigError: naming the first field that is unknown, missing, mistyped or out of range.
    """
    config = _build(cls, table, "")
    validate_settings(config)
    return config


def validate_settings(config: Any) -> None:
    """Validate the settings tree ``config``: every nested table (and each table of a tuple of them) first,
    its error put under its field's name, then ``config``'s own ``validate()``.

    Raises:
        ConfigError: naming the first field out of range by its dotted path from ``config``.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            with section(f.name):
                validate_settings(value)
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                if dataclasses.is_dataclass(item):
                    with section(f"{f.name}[{i}]"):
                        validate_settings(item)
    own = getattr(config, "validate", None)
    if own is not None:
        own()


@contextlib.contextmanager
def section(table: str) -> Iterator[None]:
    """A :class:`ConfigError` raised inside names its field from the parent table ``table``: a check that a
    parent runs on a nested table's value (``with section("zenoh"): check_listeners(self.zenoh)``)."""
    try:
        yield
    except ConfigError as exc:
        raise exc.under(table) from None


def field_type(cls: type, name: str) -> Any:
    """The annotation of the dotted field ``name`` (``velocity_loop.noise_rad_s``) of the settings class ``cls``.

    Raises:
        ConfigError: on ``name``: a part of it is no field of the table it names.
    """
    node: Any = cls
    parts = name.split(".")
    for i, part in enumerate(parts):
        if not dataclasses.is_dataclass(node):
            raise ConfigError(name, f"names a field inside {'.'.join(parts[:i])}, which is a {_type_name(node)}, "
                                    "not a table")
        hints = _fields(node)
        if part not in hints:
            raise _unknown(node, name)
        node = hints[part]
    return node


def get_field(config: Any, name: str) -> Any:
    """The value of the dotted field ``name`` of the settings ``config``.

    Raises:
        ConfigError: as :func:`field_type`.
    """
    field_type(type(config), name)
    for part in name.split("."):
        config = getattr(config, part)
    return config


# --- the machinery --------------------------------------------------------------------------------------


def _fields(cls: type) -> dict[str, Any]:
    """Field name → resolved annotation."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _unknown(cls: type, path: str) -> ConfigError:
    return ConfigError(path, f"is not a field of {cls.__name__} (it has {', '.join(sorted(_fields(cls)))})")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _required(f: dataclasses.Field) -> bool:  # type: ignore[type-arg]
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


def _build(cls: type, table: Mapping[str, Any], path: str) -> Any:
    hints = _fields(cls)
    for key in table:
        if key not in hints:
            raise _unknown(cls, dotted(path, key))
    for f in dataclasses.fields(cls):
        if _required(f) and f.name not in table:
            raise ConfigError(dotted(path, f.name), f"is missing; a {cls.__name__} needs it")
    return cls(**{k: _coerce(v, hints[k], dotted(path, k)) for k, v in table.items()})


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Check ``value`` from TOML against the annotation ``tp`` and convert it (lists to tuples)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"must be a table, got {type(value).__name__}")
        return _build(tp, value, path)
    if origin in (typing.Union, types.UnionType):
        arms = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(arms) != 1:
            raise ConfigError(path, f"unsupported field type {tp!r}")  # a programming error in the settings class
        return None if value is None else _coerce(value, arms[0], path)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"must be a table, got {type(value).__name__} {value!r}")
        return dict(value)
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
    raise ConfigError(path, f"unsupported field type {tp!r}")  # a programming error in the settings class


def _as_table(obj: Any) -> dict[str, Any]:
    return {
        f.name: _as_table(getattr(obj, f.name)) if dataclasses.is_dataclass(getattr(obj, f.name)) else getattr(obj, f.name)
        for f in dataclasses.fields(obj)
    }


def _merge(base: dict[str, Any], new: Mapping[str, Any], cls: type, path: str) -> None:
    """A file's tables onto the defaults' table of ``cls``."""
    hints = _fields(cls)
    for key, value in new.items():
        if key not in hints:
            raise _unknown(cls, dotted(path, key))
        if dataclasses.is_dataclass(hints[key]):
            if not isinstance(value, Mapping):
                raise ConfigError(dotted(path, key), f"must be a table, got {value!r}")
            _merge(base[key], value, hints[key], dotted(path, key))
        else:
            base[key] = value


def _set_dotted(table: dict[str, Any], cls: type, name: str, value: Any) -> None:
    """An override onto the defaults' table of ``cls``, its name resolved as :func:`field_type` does."""
    field_type(cls, name)
    *sections, last = name.split(".")
    for part in sections:
        table = table[part]
    table[last] = value
