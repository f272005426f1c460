"""The one path from plain values (TOML, ``--set`` overrides, a checkpoint's saved config) to the
project's typed dataclass configs, and back.

:func:`from_dict` checks every key and value against the dataclass's field types (nested dataclass
fields are read from nested tables, recursively) and raises :class:`ConfigError` with a one-line
message naming the dotted key (``env.sim.hand.drive_kd must be a number, got 'x'``) and, for an
unknown key, the valid ones. Its ``base`` argument applies a partial table on top of an existing
config (overrides), so there is no second, dict-merging path. :func:`to_dict` is the inverse
(tuples as lists, nested dataclasses as tables).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal

__all__ = ["ConfigError", "from_dict", "to_dict"]


class ConfigError(ValueError):
    """A recipe file, override or saved config names an unknown key or carries a bad value."""


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """``value`` checked against (and, for lists -> tuples and ints -> floats, converted to) ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any or tp is object:
        return value
    if dataclasses.is_dataclass(tp):
        return value if isinstance(value, tp) else from_dict(tp, value, key)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key} must be one of {list(args)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _coerce(value, option, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key} must be {tp}, got {value!r}")
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{key} must be None, got {value!r}")
        return None
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            items = [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
        elif origin is tuple and args:
            if len(value) != len(args):
                raise ConfigError(f"{key} must have {len(args)} items, got {value!r}")
            items = [_coerce(v, t, f"{key}[{i}]") for i, (v, t) in enumerate(zip(value, args, strict=True))]
        else:
            items = [_coerce(v, args[0] if args else Any, f"{key}[{i}]") for i, v in enumerate(value)]
        return origin(items)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise ConfigError(f"{key} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
        return value
    raise TypeError(f"{key}: config field type {tp!r} is not supported by the loader")


def from_dict(cls: type, values: Mapping[str, Any], where: str, base: Any = None) -> Any:
    """``cls`` built from the table ``values`` (every key checked and coerced, nested dataclass
    fields from nested tables), on top of ``base`` (an instance of ``cls`` whose other fields are
    kept; None: the defaults). Unknown keys, ill-typed values and the dataclass's own
    ``__post_init__`` errors raise :class:`ConfigError` naming ``where``."""
    if not isinstance(values, Mapping):
        raise ConfigError(f"{where} must be a table of {cls.__name__} keys, got {values!r}")
    fields = [f for f in dataclasses.fields(cls) if f.init]
    valid = [f.name for f in fields]
    unknown = [k for k in values if k not in valid]
    if unknown:
        raise ConfigError(
            f"unknown key(s) {', '.join(f'{where}.{k}' for k in unknown)}; valid {where} keys: {', '.join(valid)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {f.name: getattr(base, f.name) for f in fields} if base is not None else {}
    for key, value in values.items():
        tp = hints[key]
        if dataclasses.is_dataclass(tp) and isinstance(value, Mapping):  # a partial table: on top of base's
            kwargs[key] = from_dict(tp, value, f"{where}.{key}", kwargs.get(key))
        else:
            kwargs[key] = _coerce(value, tp, f"{where}.{key}")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"bad {where} value: {' '.join(str(err).split())}") from err


def to_dict(cfg: Any) -> dict[str, Any]:
    """The dataclass ``cfg`` as plain tables (nested dataclasses as dicts, tuples as lists) that
    :func:`from_dict` turns back into ``cfg``. Non-init fields are left out, and so are fields whose
    metadata names the field they are rebuilt from (``rebuilt_from``, e.g. a mesh from its file); a
    ValueError if such a field holds a value its source does not (a value no table can carry)."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            table = {}
            for f in dataclasses.fields(v):
                source = f.metadata.get("rebuilt_from")
                if source is not None and getattr(v, f.name) is not None and getattr(v, source) is None:
                    raise ValueError(
                        f"{type(v).__name__}.{f.name} was given as a value, which a saved config cannot "
                        f"hold: give {source} instead"
                    )
                if f.init and source is None:
                    table[f.name] = plain(getattr(v, f.name))
            return table
        if isinstance(v, Mapping):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v

    return plain(cfg)
