"""Strict mapping -> frozen-dataclass conversion driven by the type hints (for scenario YAML).

``build(cls, raw, path, source)`` rejects unknown keys, missing required keys and values of
the wrong type, then constructs ``cls``; the dataclass' own ``__post_init__`` checks ranges
and raises :class:`Invalid` (key relative to the dataclass), which ``build`` turns into
``ValueError("<source>: <key.path> <problem>")``. Supported field types: ``float`` (finite;
the strings ``"pi"``/``"-pi"`` too), ``int``, ``bool``, ``str``, ``Literal``, ``X | None``,
``tuple[X, ...]``, fixed ``tuple[X, Y]``, ``Mapping[str, X]`` and nested dataclasses.
A classmethod/staticmethod ``_prepare(raw) -> raw`` may rewrite shorthands first.
Fields with ``metadata={"internal": True}`` are not keys.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal

import yaml

INTERNAL = {"internal": True}  # dataclass field metadata: not a settings key


class Invalid(ValueError):
    """A bad settings value; ``key`` is relative to the dataclass that raised it."""

    def __init__(self, key: str, msg: str) -> None:
        super().__init__(f"{key} {msg}")
        self.key, self.msg = key, msg


def check(ok: bool, key: str, msg: str) -> None:
    """Raise :class:`Invalid` ``(key, msg)`` unless ``ok``."""
    if not ok:
        raise Invalid(key, msg)


def frozen_mapping(d: Mapping[str, Any] | None = None) -> Mapping[str, Any]:
    """Read-only copy of ``d`` (for mapping fields of frozen dataclasses)."""
    return types.MappingProxyType(dict(d or {}))


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _fail(source: str | None, key: str, msg: str) -> ValueError:
    return ValueError(f"{source}: {key} {msg}") if source else Invalid(key, msg)


def build(cls: type, raw: Any, path: str, source: str) -> Any:
    """Validate ``raw`` against dataclass ``cls`` (keys, types) and construct it."""
    if not isinstance(raw, Mapping):
        raise _fail(source, path or "<top level>", f"must be a mapping, got {type(raw).__name__}")
    raw = {str(k): v for k, v in raw.items()}
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    hints = typing.get_type_hints(cls)
    try:
        if hasattr(cls, "_prepare"):
            raw = cls._prepare(raw)
        unknown = sorted(set(raw) - set(fields))
        if unknown:
            raise Invalid(unknown[0], f"is not a known key (known: {', '.join(fields)})")
        kwargs = {}
        for name, f in fields.items():
            if name in raw:
                kwargs[name] = convert(hints[name], raw[name], _join(path, name), source)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise Invalid(name, "is required")
        return cls(**kwargs)
    except Invalid as e:
        raise ValueError(f"{source}: {_join(path, e.key)} {e.msg}") from None


def convert(tp: Any, v: Any, key: str, source: str | None = None) -> Any:
    """Convert one value to the annotated type ``tp``; errors name ``key`` (and ``source``)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return convert(inner, v, key, source)
    if tp is float:
        if isinstance(v, str) and v in ("pi", "-pi"):
            return math.pi if v == "pi" else -math.pi
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _fail(source, key, f"must be a number, got {v!r}")
        if not math.isfinite(v):
            raise _fail(source, key, f"must be finite, got {v!r}")
        return float(v)
    if tp in (int, bool, str):
        if type(v) is not tp:
            raise _fail(source, key, f"must be of type {tp.__name__}, got {v!r}")
        return v
    if origin is Literal:
        if v not in args:
            raise _fail(source, key, f"must be one of {', '.join(map(str, args))}; got {v!r}")
        return v
    if origin is tuple:
        if not isinstance(v, (list, tuple)):
            raise _fail(source, key, f"must be a list, got {v!r}")
        if args[-1] is Ellipsis:
            args = (args[0],) * len(v)
        elif len(v) != len(args):
            raise _fail(source, key, f"must have {len(args)} entries, got {len(v)}")
        return tuple(convert(a, x, f"{key}[{i}]", source) for i, (a, x) in enumerate(zip(args, v)))
    if origin is Mapping:
        if not isinstance(v, Mapping):
            raise _fail(source, key, f"must be a mapping, got {v!r}")
        return frozen_mapping({str(k): convert(args[1], x, f"{key}.{k}", source)
                               for k, x in v.items()})
    if dataclasses.is_dataclass(tp):
        return build(tp, v, key, source or "<dict>")
    raise TypeError(f"unsupported settings type {tp!r}")  # programming error


def to_plain(obj: Any) -> Any:
    """Dataclass tree -> dicts / lists / scalars that ``build`` accepts again."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not f.metadata.get("internal")}
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [to_plain(v) for v in obj]
    return obj


def parse_cli(text: str) -> Any:
    """A CLI string as a YAML scalar or list; ``1e-3`` (a string in YAML 1.1) as a float."""
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v
