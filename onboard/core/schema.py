"""Configuration schemas: frozen dataclasses whose fields carry their type, default, bounds
and meaning, written once; TOML is parsed into them and rendered from them.

    @dataclass(frozen=True, slots=True)
    class ValidityConfig:
        beacon_timeout_s: float = spec(0.1, gt=0, doc="no fresh beacon this long -> ACC")

        def __post_init__(self) -> None:
            validate(self)

``validate`` checks every field's type strictly (an ``int`` field takes no ``3.7`` and no
``true``; a ``float`` field takes ints but no booleans, and only finite values) and its
bounds, and raises :class:`ConfigError` naming the field and what it must be. The TOML
side (:func:`from_table`, :func:`to_toml`) follows the same fields: a section per nested
dataclass (``toml`` renames one), ``flatten`` puts a nested dataclass's keys at its
parent's level, unknown keys are refused by name.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import types
import typing
from enum import Enum
from functools import cache
from typing import Any, TypeVar

MISSING = dataclasses.MISSING
T = TypeVar("T")

# A table of free-form options (a python-can interface's keyword arguments, say): TOML
# gives a table, the dataclass keeps it as sorted (key, value) pairs so it stays hashable.
Table = tuple[tuple[str, Any], ...]


class ConfigError(ValueError):
    """A configuration value that cannot work; the message names the key."""


def spec(default: Any = MISSING, *, factory: Any = MISSING, gt: float | None = None,
         ge: float | None = None, lt: float | None = None, le: float | None = None,
         choices: tuple[str, ...] | None = None, doc: str = "", toml: str | None = None,
         flatten: bool = False, in_toml: bool = True) -> Any:
    """A dataclass field with its bounds and meaning (see the module docstring)."""
    metadata = {"gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc,
                "toml": toml, "flatten": flatten, "in_toml": in_toml}
    if factory is not MISSING:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _optional(tp: Any) -> Any | None:
    """``X`` of ``X | None``, else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def _bounds(meta: dict[str, Any]) -> str:
    parts = []
    for key, sign in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sign} {meta[key]:g}")
    return " and ".join(parts)


def describe(tp: Any, meta: dict[str, Any] | None = None) -> str:
    """What a value of this field must be, in words."""
    meta = meta or {}
    inner = _optional(tp)
    if inner is not None:
        return describe(inner, meta)
    bounds = _bounds(meta)
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer" + (f" {bounds}" if bounds else "")
    if tp is float:
        return "a finite number" + (f" {bounds}" if bounds else "")
    if tp is str:
        if meta.get("choices"):
            return "one of " + ", ".join(repr(c) for c in meta["choices"])
        return "a string"
    if isinstance(tp, type) and issubclass(tp, Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if tp == Table:
        return "a table"
    if typing.get_origin(tp) is tuple:
        element = describe(typing.get_args(tp)[0]).removeprefix("a ").removeprefix("an ")
        return f"a list of {element}s"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _fits(tp: Any, value: Any, meta: dict[str, Any]) -> bool:
    inner = _optional(tp)
    if inner is not None:
        return value is None or _fits(inner, value, meta)
    if tp is Any:
        return True
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool) and _within(
            value, meta)
    if tp is float:
        return (isinstance(value, numbers.Real) and not isinstance(value, bool)
                and math.isfinite(value) and _within(value, meta))
    if tp is str:
        return isinstance(value, str) and (not meta.get("choices") or value in meta["choices"])
    if tp == Table:
        return isinstance(value, tuple) and all(
            isinstance(kv, tuple) and len(kv) == 2 and isinstance(kv[0], str) for kv in value)
    if typing.get_origin(tp) is tuple:
        element = typing.get_args(tp)[0]
        return isinstance(value, tuple) and all(_fits(element, v, {}) for v in value)
    if isinstance(tp, type):
        return isinstance(value, tp)
    raise TypeError(f"the schema cannot check values of type {tp!r}")  # pragma: no cover


def _within(value: float, meta: dict[str, Any]) -> bool:
    return not ((meta.get("gt") is not None and not value > meta["gt"])
                or (meta.get("ge") is not None and not value >= meta["ge"])
                or (meta.get("lt") is not None and not value < meta["lt"])
                or (meta.get("le") is not None and not value <= meta["le"]))


def validate(obj: Any) -> None:
    """Every field of a schema dataclass against its type and bounds (from __post_init__)."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if not _fits(hints[f.name], value, f.metadata):
            raise ConfigError(f"{f.name} must be {describe(hints[f.name], f.metadata)}, "
                              f"got {_shown(value)}")


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Enum):
        return repr(value.value)
    if isinstance(value, tuple):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return repr(value)


def require(condition: bool, message: str) -> None:
    """A cross-field rule of a schema (from __post_init__, after :func:`validate`)."""
    if not condition:
        raise ConfigError(message)


# ------------------------------------------------------------------------ TOML -> dataclass


def _key(f: dataclasses.Field[Any]) -> str:
    return f.metadata.get("toml") or f.name


def _toml_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.metadata.get("in_toml", True)]


def _prefix(section: str) -> str:
    return f"[{section}] " if section else ""


def _convert(tp: Any, value: Any, meta: dict[str, Any], where: str) -> Any:
    """A TOML value as the field's type, where TOML's differs (lists, tables, enums); the
    dataclass's own validation then checks it."""
    inner = _optional(tp)
    if inner is not None:
        tp = inner
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"{where} must be {describe(tp)}, got {_shown(value)}") from None
    if tp == Table:
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a table, got {_shown(value)}")
        return tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                            for k, v in value.items()))
    if typing.get_origin(tp) is tuple and isinstance(value, list):
        element = typing.get_args(tp)[0]
        return tuple(_convert(element, v, {}, where) for v in value)
    return value


def _collect(cls: type, table: dict[str, Any], section: str
             ) -> tuple[dict[str, Any], set[str]]:
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    consumed: set[str] = set()
    for f in _toml_fields(cls):
        tp = hints[f.name]
        if f.metadata.get("flatten"):
            sub, used = _collect(tp, table, section)
            kwargs[f.name] = _construct(tp, sub, section)
            consumed |= used
            continue
        key = _key(f)
        if key not in table:
            continue
        consumed.add(key)
        value = table[key]
        if dataclasses.is_dataclass(tp):
            name = f"{section}.{key}" if section else key
            if not isinstance(value, dict):
                raise ConfigError(f"[{name}] must be a table, got {_shown(value)}")
            kwargs[f.name] = from_table(tp, value, name)
        else:
            kwargs[f.name] = _convert(tp, value, f.metadata, f"{_prefix(section)}{key}")
    return kwargs, consumed


def _construct(cls: type[T], kwargs: dict[str, Any], section: str) -> T:
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{_prefix(section)}{err}") from None


def known_keys(cls: type) -> list[str]:
    keys: list[str] = []
    for f in _toml_fields(cls):
        keys += known_keys(_hints(cls)[f.name]) if f.metadata.get("flatten") else [_key(f)]
    return keys


def from_table(cls: type[T], table: dict[str, Any], section: str = "") -> T:
    """One schema dataclass from a TOML table: every key must be one of its fields."""
    kwargs, consumed = _collect(cls, table, section)
    unknown = sorted(set(table) - consumed)
    if unknown:
        raise ConfigError(f"{_prefix(section)}unknown key{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(map(repr, unknown))}; known: "
                          f"{', '.join(known_keys(cls))}")
    return _construct(cls, kwargs, section)


# ------------------------------------------------------------------------ dataclass -> TOML


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Enum):
        return json.dumps(value.value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, tuple) and all(isinstance(kv, tuple) and len(kv) == 2
                                        and isinstance(kv[0], str) for kv in value) and value:
        return "{ " + ", ".join(f"{k} = {_value(v)}" for k, v in value) + " }"
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")  # pragma: no cover


def _render(obj: Any, section: str, docs: bool, lines: list[str], tables: list[str]) -> None:
    hints = _hints(type(obj))
    for f in _toml_fields(type(obj)):
        value = getattr(obj, f.name)
        tp = hints[f.name]
        if f.metadata.get("flatten"):
            _render(value, section, docs, lines, tables)
        elif dataclasses.is_dataclass(tp):
            name = f"{section}.{_key(f)}" if section else _key(f)
            sub: list[str] = []
            _render(value, name, docs, sub, tables)
            tables.append("\n".join([f"[{name}]", *sub]))
        else:
            value_text = "{}" if tp == Table and not value else _value(value)
            line = f"{_key(f)} = {value_text}"
            if docs and f.metadata.get("doc"):
                line = f"{line:34s} # {f.metadata['doc']}"
            lines.append(line)


def to_toml(obj: Any, docs: bool = False) -> str:
    """The TOML that :func:`from_table` reads back into ``obj`` (every key written);
    ``docs`` adds each field's meaning as a comment."""
    lines: list[str] = []
    tables: list[str] = []
    _render(obj, "", docs, lines, tables)
    return "\n\n".join(part for part in ("\n".join(lines), *tables) if part) + "\n"


def field_paths(cls: type, section: str = "") -> list[tuple[str, str, Any, dict[str, Any]]]:
    """(section, key, type, metadata) of every TOML key of a schema, for documentation and
    the schema's own tests."""
    out = []
    hints = _hints(cls)
    for f in _toml_fields(cls):
        tp = hints[f.name]
        if f.metadata.get("flatten"):
            out += field_paths(tp, section)
        elif dataclasses.is_dataclass(tp):
            out += field_paths(tp, f"{section}.{_key(f)}" if section else _key(f))
        else:
            out.append((section, _key(f), tp, dict(f.metadata)))
    return out
