import dataclasses
import pathlib

import ml_collections
import pytest

from magjax.config import apply_override, load_config, to_dataclass
from magjax.data.beat2 import Beat2DataConfig
from magjax.data.prepare import PrepareConfig
from magjax.data.synthetic import SyntheticConfig
from magjax.models.fgd_encoder import FGDConfig
from magjax.models.mar import MMAGConfig
from magjax.train.fgd_task import FGDLoss
from magjax.models.motion_vae import MTAVAEConfig
from magjax.train.mmag_task import MMAGTrainConfig
from magjax.models.vae_losses import LossWeights
from magjax.train.loop import TrainConfig
from magjax.train.optim import OptimConfig
from magjax.errors import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "configs").glob("*.py"))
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
        ("--config.spekers=3", "unknown config key 'spekers'.*keys here: clip_seconds"),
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
    with pytest.raises(ConfigError, match="has no variant 'huge'; variants: default, tiny"):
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
