"""Config files: ``configs/<name>.py[:variant]`` returning an ``ml_collections.ConfigDict``.

* ``load_config("configs/synthetic.py:tiny", ["--config.speakers=2"])`` imports the file, calls its
  ``get_config("tiny")`` and applies the overrides (type-checked: ``ConfigDict`` refuses a string for
  an int; unknown keys are refused by name).
* ``to_dataclass(SyntheticConfig, cfg)`` turns a (sub-)config into the typed frozen dataclass a
  module takes at its boundary; unknown or missing fields are errors.

Every config file has a module docstring with the command, the hardware, the expected time and the
expected result, and ``VARIANTS``, the names ``get_config`` accepts.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import os
import types
import typing
from typing import Any, Sequence

import ml_collections

from magjax.errors import ConfigError


def _import_file(path: str) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(f"magjax_config_{abs(hash(path))}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise ConfigError(f"config file {path} failed to import: {type(exc).__name__}: {exc}") from None
    return module


def split_spec(spec: str) -> tuple[str, str | None]:
    """``"configs/x.py:tiny"`` -> ``("configs/x.py", "tiny")``."""
    path, sep, variant = os.fspath(spec).partition(":")
    return path, (variant or None) if sep else None


#: The shipped configs/ (next to the package in a source checkout or editable install).
SHIPPED_CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")


def resolve_config_path(path: str) -> str:
    """``path`` as given, else ``configs/<name>`` of the magjax checkout (so commands work from any cwd)."""
    if os.path.exists(path):
        return path
    shipped = os.path.join(SHIPPED_CONFIGS, os.path.basename(path))
    return shipped if os.path.exists(shipped) else path


def load_config(spec: str, overrides: Sequence[str] = ()) -> ml_collections.ConfigDict:
    """Load ``path.py[:variant]`` and apply ``--config.a.b=value`` overrides."""
    path, variant = split_spec(spec)
    path = resolve_config_path(path)
    if not os.path.exists(path):
        raise ConfigError(f"config file not found: {path}; the shipped ones are in configs/")
    module = _import_file(path)
    if not hasattr(module, "get_config"):
        raise ConfigError(f"{path} has no get_config(arg=None) function")
    variants = tuple(getattr(module, "VARIANTS", ()))
    if variant is not None and variants and variant not in variants:
        raise ConfigError(f"{path} has no variant {variant!r}; variants: {', '.join(variants)}")
    cfg = module.get_config(variant)
    if not isinstance(cfg, ml_collections.ConfigDict):
        raise ConfigError(f"{path}: get_config must return an ml_collections.ConfigDict, got {type(cfg).__name__}")
    for item in overrides:
        apply_override(cfg, item, source=path)
    return cfg


def _parse_value(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text  # bare strings: --config.data.root=data/synthetic


def apply_override(cfg: ml_collections.ConfigDict, item: str, source: str = "config") -> None:
    """Apply one ``--config.a.b=value`` (or ``a.b=value``) to ``cfg`` in place."""
    key, sep, raw = item.removeprefix("--config.").partition("=")
    if not sep or not key:
        raise ConfigError(f"config override {item!r} must look like --config.key=value")
    *parents, leaf = key.split(".")
    node = cfg
    for i, name in enumerate(parents):
        if name not in node or not isinstance(node[name], ml_collections.ConfigDict):
            raise ConfigError(f"unknown config key {'.'.join(parents[: i + 1])!r} in {source} (override {item!r})")
        node = node[name]
    if leaf not in node:
        known = ", ".join(sorted(node.keys()))
        raise ConfigError(f"unknown config key {key!r} in {source}; keys here: {known}")
    value = _parse_value(raw)
    old = node[leaf]
    if isinstance(old, tuple) and isinstance(value, list):
        value = tuple(value)
    if isinstance(old, (list, tuple)) and isinstance(value, (int, float, str)) and not isinstance(value, bool):
        value = type(old)([value])
    try:
        node[leaf] = value
    except TypeError as exc:
        raise ConfigError(
            f"config key {key!r} in {source} is {type(old).__name__}, cannot take {raw!r} ({exc})"
        ) from None


def _check_type(cls, name, hint, value):
    origin = typing.get_origin(hint)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (int, float, str, bool):
        if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
            raise ConfigError(f"{cls.__name__}.{name} must be {hint.__name__}, got {value!r}")
        return value
    if origin is tuple and isinstance(value, (list, tuple)):
        return tuple(value)
    if dataclasses.is_dataclass(hint) and isinstance(value, (dict, ml_collections.ConfigDict)):
        return to_dataclass(hint, value)
    return value


def to_dataclass(cls, cfg: ml_collections.ConfigDict | dict):
    """Build the frozen dataclass ``cls`` from a config section; names unknown/missing fields."""
    values = cfg.to_dict() if isinstance(cfg, ml_collections.ConfigDict) else dict(cfg)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} fields {unknown}; allowed: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, field in fields.items():
        if name in values:
            kwargs[name] = _check_type(cls, name, hints[name], values[name])
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{cls.__name__} needs field {name!r}")
    return cls(**kwargs)


def from_dataclass(obj) -> ml_collections.ConfigDict:
    """The inverse of ``to_dataclass`` (config files build their defaults from the dataclass)."""
    return ml_collections.ConfigDict(dataclasses.asdict(obj))
