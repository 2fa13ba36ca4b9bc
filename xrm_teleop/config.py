"""Typed configuration: dataclasses filled from TOML, validated with messages naming the field.

Each stage keeps its own config dataclass beside its code; this module only knows how to
build any of them from a mapping (``from_mapping``) and how to turn one back into plain
data for ``session.toml`` (``to_mapping``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from xrm_teleop.errors import ConfigError

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return from_mapping(typing.cast(type, tp), value, where)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            items = [_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_tp = args[0] if args else Any
            items = [_convert(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        _, val_tp = typing.get_args(tp) or (str, Any)
        return {k: _convert(v, val_tp, f"{where}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return finite(float(value), where)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    return value


def finite(value: float, where: str) -> float:
    """``value`` if it is a finite number; TOML's ``inf`` and ``nan`` are never a setting here
    (an infinite timeout hangs, a NaN gain poisons every tick), so ConfigError names the field."""
    if not math.isfinite(value):
        raise ConfigError(f"{where}: {value!r} is not allowed: every number must be finite")
    return value


def check_finite(obj: Any, where: str = "") -> None:
    """ConfigError naming the first non-finite float anywhere in a dataclass tree (its fields,
    lists, tuples and tables), including values set by defaults or by code, not only by TOML."""
    if isinstance(obj, float):
        finite(obj, where or "value")
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            check_finite(getattr(obj, f.name, None), f"{where}.{f.name}" if where else f.name)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, dict):
        for k, v in obj.items():
            check_finite(v, f"{where}.{k}" if where else str(k))


def check_limits(obj: Any, where: str = "") -> None:
    """ConfigError naming the first number outside its range (``xrm_teleop.limits``) anywhere
    in a dataclass tree: an upper bound as well as a lower one, as a huge finite timeout
    defeats a safety limit as surely as ``inf``."""
    from xrm_teleop.limits import limits_of

    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            check_limits(v, f"{where}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            check_limits(v, f"{where}.{k}" if where else str(k))
        return
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return
    limits = limits_of(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name, None)
        name = f"{where}.{f.name}" if where else f.name
        limit = limits.get(f.name)
        if limit is None:
            check_limits(value, name)
            continue
        for item, label in _numbers(value, name):
            if not limit.admits(item):
                why = f" ({limit.why})" if limit.why else ""
                shown = f"{item:.10g}" if isinstance(item, float) else repr(item)
                raise ConfigError(f"{label}: {shown} is out of range: {limit.range_text()}{why}")


def _numbers(value: Any, where: str) -> list[tuple[float, str]]:
    """The numbers in a field's value (one, a tuple or list of them, a table's values)."""
    if isinstance(value, bool) or value is None:
        return []
    if isinstance(value, (int, float)):
        return [(value, where)]
    if isinstance(value, (list, tuple)):
        return [n for i, v in enumerate(value) for n in _numbers(v, f"{where}[{i}]")]
    if isinstance(value, dict):
        return [n for k, v in value.items() for n in _numbers(v, f"{where}.{k}")]
    return []


def from_mapping(cls: type[T], data: dict[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown or ill-typed fields raise ConfigError.

    Every number must be finite (``inf`` / ``nan`` are refused, naming the field) and within
    its range (``xrm_teleop.limits``), whichever dataclass this builds: device configs from a
    rig file are covered without code of their own.
    """
    if not isinstance(data, dict):
        raise ConfigError(
            f"{where or cls.__name__}: expected a table of settings, got {data!r}"
            + (f" (write [{where}] with key = value lines under it)" if where else "")
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, cls)) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        name = f"{where}.{unknown[0]}" if where else unknown[0]
        raise ConfigError(f"{name}: unknown field (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for key, value in data.items():
        name = f"{where}.{key}" if where else key
        kwargs[key] = _convert(value, hints[key], name)
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from exc
    validate = getattr(obj, "validate", None)
    try:
        check_finite(obj)
        if callable(validate):
            validate()
        check_limits(obj)
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc}" if where else str(exc)) from None
    return obj


def to_mapping(obj: Any) -> Any:
    """Plain TOML-ready data (tables, lists, scalars) from a dataclass tree; None is dropped."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            value = to_mapping(getattr(obj, f.name))
            if value is not None:
                out[f.name] = value
        return out
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_mapping(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def read_toml(path: str | Path, missing_hint: str = "") -> dict[str, Any]:
    """The TOML file's tables, or a ConfigError naming the file (and ``missing_hint``).

    Only a regular file of at most ``reading.MAX_TOML_BYTES`` is read: a FIFO or a device
    given by mistake is refused at once instead of hanging or filling memory."""
    from xrm_teleop.reading import MAX_TOML_BYTES, read_capped

    path = Path(path)
    data = read_capped(path, "TOML", MAX_TOML_BYTES, ConfigError, missing_hint)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte {exc.start}); TOML files must be saved as UTF-8"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to be a settings file") from None


def load_toml(cls: type[T], path: str | Path) -> T:
    """Load dataclass ``cls`` from a TOML file, naming the file in any error."""
    data = read_toml(path)
    try:
        return from_mapping(cls, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


# A subject ID or rig name becomes a file or folder name: fullmatch, not match with "$" ("$"
# also matches before a final newline, "S01\n").
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def check_name(value: str, what: str = "subject ID") -> str:
    """``value`` if it is a safe name (1-64 letters, digits, '-' or '_', starting with a
    letter or digit: never a path such as ``../../x``); else ConfigError naming ``what``."""
    if not isinstance(value, str) or not SAFE_NAME.fullmatch(value):
        raise ConfigError(
            f"{what} {value!r} is not allowed: use 1-64 letters, digits, '-' or '_', "
            "starting with a letter or digit"
            + (" (a pseudonym such as S01, never a name)" if what == "subject ID" else "")
        )
    return value


def check(condition: bool, field: str, message: str) -> None:
    """Raise ConfigError naming ``field`` unless ``condition`` holds (for validate() methods)."""
    if not condition:
        raise ConfigError(f"{field}: {message}")
