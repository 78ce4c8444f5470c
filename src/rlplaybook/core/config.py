"""Typed, strict configs: dataclasses whose fields carry help text and allowed ranges.

Every config is a flat dataclass. Values arrive as YAML mappings or `--set key=value`
strings; `coerce` turns them into the field's type and checks its range, and an unknown
key is an error with close-match suggestions, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal, Union

import yaml

from rlplaybook.core.errors import ConfigError, unknown


def param(
    default: Any,
    help: str,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
) -> Any:
    """A config field with help text and an optional closed (or left-open) range."""
    meta = {"help": help, "min": min, "max": max, "min_exclusive": min_exclusive}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def fields_of(cls_or_obj: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(cls_or_obj)}


def field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " | ".join(type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        return f"tuple of {type_name(args[0])}" if args else "tuple"
    if origin is dict:
        return "mapping"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


# Every YAML we read is small: a document past these is refused before it is built, so an
# alias bomb ("billion laughs", which expands when the value is later walked or copied) or
# a giant file never reaches the config system.
MAX_YAML_BYTES = 1 << 20
MAX_YAML_ALIASES = 32
MAX_YAML_NODES = 20_000


def safe_yaml(text: str, source: str) -> Any:
    """`yaml.safe_load(text)` with the limits above; over a limit is a ConfigError."""
    if len(text) > MAX_YAML_BYTES:
        raise ConfigError(f"{source} is {len(text):,} characters of YAML; at most "
                          f"{MAX_YAML_BYTES:,} are read")
    aliases = nodes = 0
    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, yaml.AliasEvent):
            aliases += 1
            if aliases > MAX_YAML_ALIASES:
                raise ConfigError(f"{source} uses more than {MAX_YAML_ALIASES} YAML aliases (*name); "
                                  "write the values out")
        elif isinstance(event, yaml.NodeEvent):
            nodes += 1
            if nodes > MAX_YAML_NODES:
                raise ConfigError(f"{source} has more than {MAX_YAML_NODES:,} YAML nodes")
    return yaml.safe_load(text)


def parse_scalar(text: str) -> Any:
    """Parse a `--set` value the way YAML would (safe loader: no tags, no objects)."""
    try:
        return safe_yaml(text, f"value {text[:40]!r}") if text.strip() else ""
    except yaml.YAMLError:
        return text


def coerce(key: str, value: Any, tp: Any) -> Any:
    """Convert `value` to type `tp` or raise ConfigError naming the key, value and type."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"config key {key!r}: value {value!r} is not a {type_name(tp)}")
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
            if type(None) in args:
                return None
            raise bad
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(key, value, arg)
            except ConfigError:
                continue
        raise bad
    if origin is Literal:
        choices = typing.get_args(tp)
        if value in choices:
            return value
        raise ConfigError(unknown(f"value for {key!r}:", value, [str(c) for c in choices]))
    if origin is tuple:
        (inner, *_rest) = typing.get_args(tp) or (Any,)
        if isinstance(value, str) and value.strip()[:1] in ("[", "("):  # a YAML flow list
            parsed = parse_scalar(value.strip().replace("(", "[").replace(")", "]"))
            value = parsed if isinstance(parsed, list) else value
        if isinstance(value, str):
            value = [parse_scalar(v) for v in value.split(",") if v.strip()]
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, (list, tuple)):
            raise bad
        return tuple(coerce(key, v, inner) for v in value)
    if origin is dict or tp is dict:
        if isinstance(value, str):
            value = parse_scalar(value)
        if not isinstance(value, Mapping):
            raise bad
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "on", "off"):
            return value.lower() in ("true", "yes", "on")
        raise bad
    if tp is int:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                as_float = float(value.replace("_", ""))
            except ValueError:
                raise bad from None
            if as_float.is_integer():
                return int(as_float)
        raise bad
    if tp is float:
        if isinstance(value, bool):
            raise bad
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise bad from None
        raise bad
    if tp is str:
        if isinstance(value, (str, int, float)) and not isinstance(value, bool):
            return str(value)
        raise bad
    raise ConfigError(f"config key {key!r}: unsupported field type {tp!r}")


def check_range(key: str, value: Any, meta: Mapping[str, Any]) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    numbers = value if isinstance(value, tuple) else (value,)
    for v in numbers:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"config key {key!r}: value {v!r} is not finite")
        too_low = lo is not None and (v <= lo if meta.get("min_exclusive") else v < lo)
        too_high = hi is not None and v > hi
        if too_low or too_high:
            raise ConfigError(f"config key {key!r}: value {v!r} is out of range {range_text(meta)}")


def range_text(meta: Mapping[str, Any]) -> str:
    """'[0, 1]', '(0, inf)': an infinite end is open, since infinite values are refused."""
    lo, hi = meta.get("min"), meta.get("max")
    left = "(" if meta.get("min_exclusive") or lo is None else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s, right = ("inf", ")") if hi is None else (f"{hi:g}", "]")
    return f"{left}{lo_s}, {hi_s}{right}"


def apply_overrides(cfg: Any, overrides: Mapping[str, Any], source: str = "") -> Any:
    """Return a copy of dataclass `cfg` with `overrides` coerced and range-checked."""
    fields = fields_of(cfg)
    types_ = field_types(type(cfg))
    changes = {}
    for key, value in overrides.items():
        if key not in fields:
            where = f" in {source}" if source else ""
            raise ConfigError(unknown(f"config key{where}", key, fields))
        value = coerce(key, value, types_[key])
        check_range(key, value, fields[key].metadata)
        changes[key] = value
    return dataclasses.replace(cfg, **changes)


def validate(cfg: Any) -> Any:
    """Check every field of `cfg` (defaults included) against its type and range."""
    types_ = field_types(type(cfg))
    for name, f in fields_of(cfg).items():
        value = coerce(name, getattr(cfg, name), types_[name])
        check_range(name, value, f.metadata)
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain YAML-safe dict (tuples become lists)."""
    out = {}
    for name in fields_of(cfg):
        v = getattr(cfg, name)
        out[name] = list(v) if isinstance(v, tuple) else v
    return out


def parse_set_args(pairs: Iterable[str]) -> dict[str, Any]:
    """`["lr=3e-4", "hidden_sizes=64,64"]` -> {"lr": "3e-4", ...}: raw text, which `coerce`
    turns into the field's type (so `progress=off` stays the string 'off', not YAML's False)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        out[key] = value
    return out


def load_yaml(path: str) -> dict[str, Any]:
    """Safe-load a YAML mapping; tags (python objects) are refused by the safe loader."""
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read(MAX_YAML_BYTES + 1)
        data = safe_yaml(text, f"config file {path!r}")
    except FileNotFoundError:
        raise ConfigError(f"config file {path!r} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {path!r} is a folder, not a YAML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config file {path!r} is not UTF-8 text") from None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"config file {path!r} is not safe YAML: {first}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path!r} must hold a mapping, got {type(data).__name__}")
    return data


def describe(cfg_cls: type) -> list[tuple[str, str, str, str]]:
    """(name, type, default, help) rows for `--help` listings."""
    rows = []
    types_ = field_types(cfg_cls)
    for f in dataclasses.fields(cfg_cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = "required"
        meta = f.metadata
        rng = ""
        if meta.get("min") is not None or meta.get("max") is not None:
            rng = " " + range_text(meta)
        rows.append((f.name, type_name(types_[f.name]), repr(default), meta.get("help", "") + rng))
    return rows


# ---- gradient backends (ppo_backend, dqn_backend, sac_backend) --------------------------------
def off_default(config: Any, names: Iterable[str]) -> str | None:
    """'name=value (autograd only)' for the first of `names` (sorted) whose value is not its
    field's default, else None: why a hand-derived backend that leaves those fields to
    autograd cannot take this config."""
    fields = {f.name: f for f in dataclasses.fields(config)}
    for name in sorted(names):
        value, field = getattr(config, name), fields[name]
        default = field.default if field.default_factory is dataclasses.MISSING else field.default_factory()
        if value != default:
            shown = str(value).lower() if isinstance(value, bool) else value
            return f"{name}={shown} (autograd only)"
    return None


def takes_fast_backend(selector: str, choice: str, reason: str | None) -> bool:
    """The one rule of every `*_backend` field: autograd never takes the fast backend, fast
    always does (a ConfigError naming `reason` where it cannot), auto wherever there is no
    reason."""
    if choice == "autograd":
        return False
    if reason is not None and choice == "fast":
        raise ConfigError(f"{selector}=fast cannot compute this update: {reason} "
                          f"(allowed: {selector}=auto, autograd)")
    return reason is None
