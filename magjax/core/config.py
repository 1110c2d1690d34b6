"""Config files: ``configs/<name>.py[:arg]`` returning an ``ml_collections.ConfigDict``.

* ``load_config("configs/mtavae_beat2.py:vae,tiny", ["--config.train.steps=3000"], command="train vae")``
  imports the file, calls its ``get_config("vae,tiny")``, checks that it is a config of that command,
  and applies the overrides (type-checked: ``ConfigDict`` refuses a string for an int; unknown keys are
  refused by name).
* ``parse_arg`` is how every config file reads its ``arg``: comma-separated bare names and
  ``key=value`` items (big_vision's convention), e.g. ``file.py:vae,tiny`` or ``file.py:tiny,steps=3000``.
* ``to_dataclass(SyntheticConfig, cfg)`` turns a (sub-)config into the typed frozen dataclass a module
  takes at its boundary; unknown or missing fields are errors.

Every shipped config file has a module docstring with the command, the hardware, the expected time and
the expected result; ``COMMAND``, the command it configures; and ``VARIANTS``, its named variants. The
shipped files travel with the package (``magjax.configs``), so ``configs/<name>.py`` resolves from any
working directory and from a regular install.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.resources
import importlib.util
import os
import types
import typing
from collections.abc import Sequence
from typing import Any

import ml_collections

from magjax.core.errors import ConfigError

#: The command each shipped config file is for, and the sections that command reads.
COMMAND_CONFIGS = {
    "make-data synthetic": ("configs/synthetic.py", ("speakers", "minutes", "clip_seconds", "seed")),
    "info": ("configs/beat2.py", ("root", "speakers")),
    "prepare": ("configs/prepare.py", ("data", "prepare")),
    "train vae": ("configs/mtavae_beat2.py", ("model", "loss", "optim", "train")),
    "train mmag": ("configs/mag_beat2.py", ("model", "stage2", "optim", "train", "use_hubert")),
    "train evaluator": ("configs/fgd_evaluator.py", ("model", "loss", "optim", "train")),
}


@dataclasses.dataclass(frozen=True)
class OneOf:
    """A config-file setting with fixed choices; a bare choice in the arg selects it (``file.py:vqvae``)."""

    default: str
    choices: tuple[str, ...]


def parse_arg(arg: str | None, **spec) -> ml_collections.ConfigDict:
    """A config file's ``get_config(arg)`` argument as typed settings (big_vision's ``parse_arg``).

    ``arg`` is comma-separated items: ``key=value`` (converted to the default's type), a bare name of a
    bool setting (turns it on: ``tiny``) or a bare choice of a ``OneOf`` setting (``vqvae``). ``spec``
    gives every setting's default: a bool, int, float, str or ``OneOf``. An unknown item, a bad value or
    two choices for one setting is a ``ConfigError`` that lists what the file takes::

        parse_arg("vae,tiny,steps=3000", row=OneOf("mta_vae", ROWS), tiny=False, steps=0)
        # -> ConfigDict(row="vae", tiny=True, steps=3000)
    """
    values = {k: (v.default if isinstance(v, OneOf) else v) for k, v in spec.items()}
    chosen: dict[str, str] = {}

    def takes() -> str:
        items = [f"{k}={'|'.join(v.choices)}" if isinstance(v, OneOf) else (k if isinstance(v, bool) else f"{k}=<{type(v).__name__}>")
                 for k, v in spec.items()]
        return ", ".join(items)

    for item in [a.strip() for a in (arg or "").split(",") if a.strip()]:
        key, sep, raw = item.partition("=")
        if sep:
            if key not in spec:
                raise ConfigError(f"unknown setting {key!r} in {item!r}; this config takes: {takes()}")
            kind = spec[key]
            if isinstance(kind, OneOf):
                if raw not in kind.choices:
                    raise ConfigError(f"{key}={raw!r}: choose one of {', '.join(kind.choices)}")
                values[key] = raw
            elif isinstance(kind, bool):
                if raw.lower() not in ("true", "false", "1", "0"):
                    raise ConfigError(f"{key}={raw!r}: give true or false")
                values[key] = raw.lower() in ("true", "1")
            else:
                try:
                    values[key] = type(kind)(raw)
                except ValueError:
                    raise ConfigError(f"{key}={raw!r}: must be {type(kind).__name__}") from None
            continue
        if isinstance(spec.get(item), bool):
            values[item] = True
            continue
        owners = [k for k, v in spec.items() if isinstance(v, OneOf) and item in v.choices]
        if not owners:
            raise ConfigError(f"unknown variant {item!r}; this config takes: {takes()}")
        if owners[0] in chosen:
            raise ConfigError(f"{chosen[owners[0]]!r} and {item!r} both set {owners[0]}; give one")
        chosen[owners[0]] = item
        values[owners[0]] = item
    return ml_collections.ConfigDict(values)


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


def shipped_config_dir() -> str:
    """Where the shipped config files are: the installed ``magjax.configs`` package, else the ``configs/``
    folder next to the package (a source checkout on ``PYTHONPATH``)."""
    try:
        return str(importlib.resources.files("magjax.configs"))
    except ModuleNotFoundError:
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # magjax/core/config.py -> root
        return os.path.join(root, "configs")


def resolve_config_path(path: str) -> str:
    """``path`` as given when it exists, else the shipped config of that name (``configs/<name>.py``), so
    the shipped specs work from any working directory and from an installed wheel."""
    if os.path.exists(path) or os.path.dirname(os.path.normpath(path)) not in ("", "configs"):
        return path
    shipped = os.path.join(shipped_config_dir(), os.path.basename(path))
    return shipped if os.path.exists(shipped) else path


def load_config(spec: str, overrides: Sequence[str] = (), command: str | None = None) -> ml_collections.ConfigDict:
    """Load ``path.py[:arg]`` and apply ``--config.a.b=value`` overrides. With ``command`` (a key of
    ``COMMAND_CONFIGS``, e.g. ``"train vae"``) a config of another command, or one without the sections
    the command reads, is a ``ConfigError`` naming the file, what it is for and the config expected."""
    path, variant = split_spec(spec)
    path = resolve_config_path(path)
    if not os.path.exists(path):
        raise ConfigError(f"config file not found: {path}; the shipped ones are {', '.join(c for c, _ in COMMAND_CONFIGS.values())}")
    module = _import_file(path)
    if not hasattr(module, "get_config"):
        raise ConfigError(f"{path} has no get_config(arg=None) function")
    expected, sections = COMMAND_CONFIGS.get(command, (None, ()))
    declared = getattr(module, "COMMAND", None)
    if command and declared and declared != command:
        raise ConfigError(f"{path} is the config of `magjax {declared}`, not of `magjax {command}`; give {expected}[:variant]")
    try:
        cfg = module.get_config(variant)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if not isinstance(cfg, ml_collections.ConfigDict):
        raise ConfigError(f"{path}: get_config must return an ml_collections.ConfigDict, got {type(cfg).__name__}")
    missing = [k for k in sections if k not in cfg]
    if missing:
        raise ConfigError(f"{path} lacks {', '.join(missing)}, which `magjax {command}` reads; give {expected}[:variant] "
                          "or a config built like it")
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
        args = typing.get_args(hint)
        item = args[0] if len(args) == 2 and args[1] is Ellipsis else None
        if item is not None and dataclasses.is_dataclass(item):
            return tuple(to_dataclass(item, v) if isinstance(v, (dict, ml_collections.ConfigDict)) else v for v in value)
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
    try:
        return cls(**kwargs)
    except ValueError as e:  # a dataclass's own check of its values (__post_init__)
        raise ConfigError(f"{cls.__name__}: {e}") from None


def from_dataclass(obj) -> ml_collections.ConfigDict:
    """The inverse of ``to_dataclass`` (config files build their defaults from the dataclass)."""
    return ml_collections.ConfigDict(dataclasses.asdict(obj))
