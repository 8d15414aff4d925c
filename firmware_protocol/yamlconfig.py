"""Strict loading of YAML config files into frozen dataclasses.

Both sides of the link (controller and emulator) read their configs through this, so a
user gets the same one-line error everywhere: file, key, what is wrong, what is allowed.
"""

from __future__ import annotations

import copy
import dataclasses
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import yaml


class ConfigError(ValueError):
    """A config file that cannot be used; the message is one line for the user."""


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ConfigError(f"{path}: invalid YAML{where}: {problem}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping of keys, got {type(data).__name__}")
    return data


def check_range(name: str, value: float, low: float | None = None, high: float | None = None,
                *, low_open: bool = False) -> None:
    """Raise ValueError naming `name` unless low (<|<=) value <= high."""
    too_low = low is not None and (value <= low if low_open else value < low)
    too_high = high is not None and value > high
    if too_low or too_high:
        lo = "-inf" if low is None else f"{low:g}"
        hi = "inf" if high is None else f"{high:g}"
        bracket = "(" if low_open else "["
        raise ValueError(f"{name}={value:g} is out of range, allowed {bracket}{lo}, {hi}]")


def build(cls: type, data: Any, source: str, where: str = "", base: Any = None) -> Any:
    """Instantiate dataclass `cls` from a mapping, checking keys, types and ranges.

    Keys left out keep their defaults; with `base` (an instance) they keep base's values,
    so a config may override one key of a section whose defaults are not the class's.
    """
    label = where or "top level"
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {label}: expected a mapping, got {_kind(data)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    refused: dict[str, str] = getattr(cls, "REFUSED_KEYS", {})  # a key some user will try, and why not
    for name in data:
        if name in refused:
            raise ConfigError(f"{source}: {_join(where, str(name))}: {refused[name]}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{source}: {_join(where, str(unknown[0]))}: unknown key, "
                          f"allowed: {', '.join(sorted(fields))}")
    kwargs = {}
    for name, field in fields.items():
        key = _join(where, name)
        if name in data:
            inner_base = getattr(base, name) if base is not None else (
                field.default if dataclasses.is_dataclass(field.default) else None)
            kwargs[name] = _convert(hints[name], data[name], source, key, inner_base)
        elif (base is None and field.default is dataclasses.MISSING
              and field.default_factory is dataclasses.MISSING):
            raise ConfigError(f"{source}: {key}: required key is missing")
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{source}: {label}: {exc}") from None


def _convert(hint: Any, value: Any, source: str, key: str, base: Any = None) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return build(hint, value, source, key, base)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, source, key)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{source}: {key}: {value!r} is not allowed, allowed: "
                              f"{', '.join(repr(a) for a in args)}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{source}: {key}: expected a list, got {_kind(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: {key}: expected a list of {len(args)} items, got {len(value)}")
        return tuple(_convert(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {key}: expected a mapping, got {_kind(value)}")
        if args[1] is Any:  # a section another program's schema checks (the emulator's, in a HIL config)
            bad = next((k for k in value if not isinstance(k, str)), None)
            if bad is not None:
                raise ConfigError(f"{source}: {key}: {bad!r}: a key must be a name")
            return copy.deepcopy(value)
        return {_convert(args[0], k, source, key): _convert(args[1], v, source, f"{key}.{k}")
                for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {key}: expected a number, got {_kind(value)}")
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{source}: {key}: expected a finite number, got {value}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {key}: expected a whole number, got {_kind(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {key}: expected true or false, got {_kind(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {key}: expected a string, got {_kind(value)}")
        return value
    raise TypeError(f"unsupported config type {hint!r} at {key}")


def _kind(value: Any) -> str:
    return "nothing" if value is None else f"{type(value).__name__} {value!r}"[:60]


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


# --set KEY=VALUE: one key of a command's own config, changed on the command line.
SET_HELP = ("change one key of the config: KEY a dotted path in it (experiment.slip_ref), VALUE a YAML "
            "scalar or flow list ([0.1, 0.2]); checked as the file is, and wins over it; repeatable")


def add_set_option(parser: Any, help: str = SET_HELP) -> None:
    """--set KEY=VALUE (repeatable) on an argparse parser: args.set, a list of (KEY, VALUE)."""
    import argparse

    def parse(text: str) -> tuple[str, Any]:
        try:
            return parse_set(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parser.add_argument("--set", action="append", type=parse, default=[], metavar="KEY=VALUE", help=help)


def parse_set(text: str) -> tuple[str, Any]:
    """`KEY=VALUE` -> (KEY, the YAML value); ValueError in one line (an argparse type)."""
    key, sep, raw = text.partition("=")
    if not sep or not key or any(not part for part in key.split(".")):
        raise ValueError(f"--set {text}: expected KEY=VALUE, KEY a dotted path such as experiment.slip_ref")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise ValueError(f"--set {text}: {raw!r} is not a YAML value") from None
    scalars = (str, int, float, bool, type(None))
    if not (isinstance(value, scalars) or (isinstance(value, list) and all(isinstance(v, scalars) for v in value))):
        raise ValueError(f"--set {text}: VALUE must be a YAML scalar or flow list, not a {type(value).__name__}")
    return key.strip(), value


def set_key(data: dict[str, Any], key: str, value: Any, source: str) -> None:
    """data[a][b]... = value for the dotted `key`, making the sections it names."""
    *sections, last = key.split(".")
    node = data
    for i, part in enumerate(sections):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{source}: {'.'.join(sections[:i + 1])}: is a value, not a section (in {key})")
    node[last] = value


def with_sets(data: dict[str, Any], sets: Sequence[tuple[str, Any]], source: str) -> dict[str, Any]:
    """A copy of `data` with each (KEY, VALUE) of --set in it, in order."""
    out = copy.deepcopy(data)
    for key, value in sets:
        set_key(out, key, value, source)
    return out


def merged(low: dict[str, Any], high: dict[str, Any]) -> dict[str, Any]:
    """`high` over `low`: mappings merged key by key, anything else (a value, a list) replaced."""
    out = copy.deepcopy(low)
    for key, value in high.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_with_sets(cls: type, path: str | None, sets: Sequence[tuple[str, Any]] = ()) -> Any:
    """`cls` from the YAML file at `path` (None: the built-in defaults) with --set applied;
    ConfigError names the file (or --set) and the key."""
    data = load_yaml(path) if path else {}
    source = str(path) if path else "the built-in config"
    if sets:
        source += " with --set"
    return build(cls, with_sets(data, sets, source), source)
