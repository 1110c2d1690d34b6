import dataclasses
import os
import pathlib
import subprocess
import sys

import ml_collections
import pytest

from magjax.core.config import COMMAND_CONFIGS, OneOf, apply_override, load_config, parse_arg, to_dataclass
from magjax.core.errors import ConfigError
from magjax.models.configs import FGDConfig, LossWeights, MMAGConfig, MTAVAEConfig
from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
from magjax.train.configs import FGDLoss, MMAGTrainConfig, OptimConfig, TrainConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = sorted(p for p in (ROOT / "configs").glob("*.py") if p.name != "__init__.py")
# Which typed dataclass each config file becomes at the module boundary.
# A class, or {section: class} for files with several sections.
TARGETS = {
    "synthetic.py": SyntheticConfig,
    "beat2.py": Beat2DataConfig,
    "prepare.py": {"data": Beat2DataConfig, "prepare": PrepareConfig},
    "mtavae_beat2.py": {"model": MTAVAEConfig, "loss": LossWeights, "optim": OptimConfig, "train": TrainConfig},
    "fgd_evaluator.py": {"model": FGDConfig, "loss": FGDLoss, "optim": OptimConfig, "train": TrainConfig},
    "mag_beat2.py": {"model": MMAGConfig, "stage2": MMAGTrainConfig, "optim": OptimConfig, "train": TrainConfig},
}
SCALAR_KEYS = {"variant", "use_hubert"}  # plain settings, not dataclass sections


def _variants(path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("cfg", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.__doc__ and all(w in mod.__doc__ for w in ("Command:", "Hardware:", "Time:", "Result:")), path.name
    assert mod.VARIANTS, path.name
    assert COMMAND_CONFIGS[mod.COMMAND][0] == f"configs/{path.name}", path.name  # the command it is for, and back
    return mod.VARIANTS


def test_every_config_file_is_known():
    assert {p.name for p in CONFIGS} == set(TARGETS)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_variant_loads_and_validates(path):
    for variant in (None,) + tuple(_variants(path)):
        spec = str(path) if variant is None else f"{path}:{variant}"
        cfg = load_config(spec)
        assert isinstance(cfg, ml_collections.ConfigDict)
        target = TARGETS[path.name]
        sections = target.items() if isinstance(target, dict) else [(None, target)]
        assert isinstance(target, type) or set(cfg.keys()) - SCALAR_KEYS == set(target)
        for section, cls in sections:
            obj = to_dataclass(cls, cfg if section is None else cfg[section])
            assert dataclasses.is_dataclass(obj)
            with pytest.raises(dataclasses.FrozenInstanceError):
                setattr(obj, dataclasses.fields(obj)[0].name, None)


def test_overrides_are_typed():
    cfg = load_config(f"{ROOT}/configs/synthetic.py:tiny", ["--config.speakers=3", "--config.minutes=2"])
    assert cfg.speakers == 3 and cfg.minutes == 2.0
    assert to_dataclass(SyntheticConfig, cfg).speakers == 3
    cfg = load_config(f"{ROOT}/configs/beat2.py", ["--config.speakers=[2, 4]", "--config.root=/data/beat"])
    assert to_dataclass(Beat2DataConfig, cfg).speakers == (2, 4) and cfg.root == "/data/beat"


@pytest.mark.parametrize(
    "override, message",
    [
        ("--config.spekers=3", "unknown config key 'spekers'.*keys here: audio_tail_seconds, clip_seconds"),
        ("--config.speakers=many", "is int, cannot take 'many'"),
        ("--config.speakers", "must look like --config.key=value"),
        ("--config.seed.x=1", "unknown config key 'seed'"),
    ],
)
def test_bad_overrides(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(f"{ROOT}/configs/synthetic.py", [override])


def test_bad_specs_and_dataclass_fields(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(str(tmp_path / "nope.py"))
    with pytest.raises(ConfigError, match="unknown variant 'huge'; this config takes: default, tiny, speakers=<int>"):
        load_config(f"{ROOT}/configs/synthetic.py:huge")
    broken = tmp_path / "broken.py"
    broken.write_text("import not_a_module\n")
    with pytest.raises(ConfigError, match="failed to import"):
        load_config(str(broken))
    with pytest.raises(ConfigError, match=r"unknown SyntheticConfig fields \['colour'\]"):
        to_dataclass(SyntheticConfig, {"colour": 1})
    with pytest.raises(ConfigError, match="SyntheticConfig.speakers must be int"):
        to_dataclass(SyntheticConfig, {"speakers": "2"})
    cfg = ml_collections.ConfigDict({"a": 1})
    apply_override(cfg, "a=2")
    assert cfg.a == 2


def test_parse_arg_reads_names_and_typed_settings():
    spec = dict(row=OneOf("mta_vae", ("mta_vae", "vae", "vqvae")), tiny=False, steps=0, lr=0.1)
    a = parse_arg("vae,tiny,steps=3000,lr=0.5", **spec)
    assert (a.row, a.tiny, a.steps, a.lr) == ("vae", True, 3000, 0.5)
    assert parse_arg(None, **spec).to_dict() == {"row": "mta_vae", "tiny": False, "steps": 0, "lr": 0.1}
    assert parse_arg("row=vqvae,tiny=false", **spec).row == "vqvae"
    for arg, message in (("huge", "unknown variant 'huge'; this config takes: row=mta_vae|vae|vqvae, tiny, steps=<int>"),
                         ("steps=many", "steps='many': must be int"), ("vae,vqvae", "'vae' and 'vqvae' both set row"),
                         ("row=big", "choose one of mta_vae, vae, vqvae"), ("depth=3", "unknown setting 'depth'")):
        with pytest.raises(ConfigError, match=message):
            parse_arg(arg, **spec)


def test_steps_sets_the_run_and_its_schedule():
    for name in ("mtavae_beat2.py:vae,tiny,steps=77", "mag_beat2.py:tiny,steps=77", "fgd_evaluator.py:tiny,steps=77"):
        cfg = load_config(f"{ROOT}/configs/{name}")
        assert cfg.train.steps == cfg.optim.total_steps == 77, name


@pytest.mark.parametrize("command", sorted(COMMAND_CONFIGS))
def test_a_config_of_another_command_is_refused_by_name(command):
    expected = COMMAND_CONFIGS[command][0]
    for other, (path, _) in COMMAND_CONFIGS.items():
        if other == command:
            assert load_config(f"{ROOT}/{path}", command=command)
            continue
        with pytest.raises(ConfigError, match=f"is the config of `magjax {other}`, not of `magjax {command}`; give {expected}"):
            load_config(f"{ROOT}/{path}", command=command)


def test_a_config_without_the_sections_a_command_reads_is_refused(tmp_path):
    own = tmp_path / "mine.py"
    own.write_text("import ml_collections\n\ndef get_config(arg=None):\n    return ml_collections.ConfigDict({'model': {}})\n")
    with pytest.raises(ConfigError, match="lacks loss, optim, train, which `magjax train vae` reads; give configs/mtavae_beat2.py"):
        load_config(str(own), command="train vae")


def test_config_files_import_only_config_dataclasses():
    """Loading every shipped config imports no JAX, Flax, orbax or grain (the dataclasses live apart from the
    modules that use them)."""
    code = ("import sys\nfrom magjax.core.config import COMMAND_CONFIGS, load_config\n"
            "for command, (path, _) in COMMAND_CONFIGS.items():\n    load_config(path, command=command)\n"
            "print(sorted(m for m in ('jax', 'flax', 'orbax', 'grain', 'optax', 'torch') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.strip() == "[]"


def test_shipped_configs_resolve_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for command, (path, _) in COMMAND_CONFIGS.items():
        assert load_config(path, command=command)


def test_a_source_checkout_without_install_finds_its_configs(monkeypatch):
    """magjax imported from a tree that is not installed (no ``magjax.configs`` package): the tree's configs/."""
    import importlib.resources

    from magjax.core import config

    def missing(name):
        raise ModuleNotFoundError(name)

    monkeypatch.setattr(importlib.resources, "files", missing)
    where = config.shipped_config_dir()
    assert os.path.isfile(os.path.join(where, "mag_beat2.py")), where


def test_prepare_tiny_is_the_quick_demos_cache():
    """``reproduce_tables.py --quick`` prepares with configs/prepare.py:tiny, the demo with QUICK_PREPARE: one cache."""
    from magjax.commands.demo import QUICK_PREPARE

    assert to_dataclass(PrepareConfig, load_config("configs/prepare.py:tiny").prepare) == QUICK_PREPARE
