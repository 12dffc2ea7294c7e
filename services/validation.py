"""One validation helper for every configuration class (frozen dataclasses of typed parameters).

A configuration class calls :func:`check_fields` in its ``__post_init__`` (types from the
annotations: ``bool``, ``int``, ``float``, ``str``, ``X | None``, ``tuple[...]``; numbers are
checked finite, tuples are normalised from lists), then states its ranges and cross-field rules
with :func:`need`. :func:`from_mapping` rebuilds a configuration from its JSON form, refusing
unknown keys, and :func:`to_mapping` writes that form. Every message names the field with its
dotted path (``verify.dt_cap_px``), so a user who wrote a bad override knows which one.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")

_PREFIX_ATTR = "_config_prefix"


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field."""


def prefix_of(obj: Any) -> str:
    """The dotted name under which ``obj``'s fields are reported (``ClassVar _config_prefix``)."""
    return str(getattr(type(obj), _PREFIX_ATTR, type(obj).__name__))


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        plural = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}
        if len(set(args)) == 1 and args[0] in plural:
            count = "" if Ellipsis in typing.get_args(tp) else f"{len(args)} "
            return f"a list of {count}{plural[args[0]]}"
        return "a list of " + ", ".join(_describe(a) for a in args)
    names = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}
    if tp is type(None):
        return "null"
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """``value`` checked against the annotation ``tp`` (and normalised: ints to floats, lists to tuples)."""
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
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(exc)
        raise ConfigError(f"{where} must be {_describe(tp)}, got {value!r}")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be {_describe(tp)}, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{k}]") for k, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where} must have {len(args)} entries, got {value!r}")
        return tuple(_coerce(v, a, f"{where}[{k}]") for k, (v, a) in enumerate(zip(value, args, strict=True)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, tp):
            raise ConfigError(f"{where} must be a {tp.__name__}, got {type(value).__name__}")
        return value
    return value


def check_fields(obj: Any) -> None:
    """Check (and normalise in place) every field of a frozen configuration dataclass against its annotation."""
    prefix = prefix_of(obj)
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        if f.name.startswith("_") or f.name not in hints:
            continue
        value = getattr(obj, f.name)
        checked = _coerce(value, hints[f.name], f"{prefix}.{f.name}" if prefix else f.name)
        if checked is not value:
            object.__setattr__(obj, f.name, checked)


def need(obj: Any, ok: bool, name: str, expected: str) -> None:
    """Raise :class:`ConfigError` ``"<prefix>.<name> must be <expected>, got <value>"`` unless ``ok``."""
    if not ok:
        prefix = prefix_of(obj)
        raise ConfigError(f"{prefix + '.' if prefix else ''}{name} must be {expected}, got {getattr(obj, name)!r}")


def from_mapping(cls: type[T], data: Any, converters: Mapping[str, Any] | None = None) -> T:
    """Build ``cls`` from its JSON form; missing keys take their defaults.

    Nested configuration dataclasses are rebuilt from nested objects; ``converters`` maps a field
    name to a function building its value from the JSON (for fields that are not plain types).

    Raises
    ------
    ConfigError
        If ``data`` is not an object, has unknown keys, or a value is invalid (naming the field).
    """
    prefix = str(getattr(cls, _PREFIX_ATTR, cls.__name__))
    label = prefix or "the configuration"
    if not isinstance(data, Mapping):
        raise ConfigError(f"{label} must be a JSON object, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown {label} parameter(s): {', '.join(unknown)}; expected some of {', '.join(sorted(names))}"
        )
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if converters and key in converters:
            kwargs[key] = converters[key](value)
            continue
        tp = hints.get(key)
        if isinstance(tp, type) and dataclasses.is_dataclass(tp) and hasattr(tp, _PREFIX_ATTR):
            kwargs[key] = from_mapping(tp, value)
        elif typing.get_origin(tp) is tuple and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def to_mapping(obj: Any) -> dict[str, Any]:
    """The JSON form of a configuration dataclass: tuples become lists, nested configurations objects."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return to_mapping(v) if hasattr(type(v), _PREFIX_ATTR) else v
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        return v

    return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if not f.name.startswith("_")}
