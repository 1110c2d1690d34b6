"""Every Table 3 row trains through the CLI at tiny size; the full-size rows build (shape-only).

The training tests run the lower-body VAE alone (``--config.model.parts``): it has every loss term a row can
have (rotation, translation, foot contact, KL or VQ, the alignment terms), and one part compiles in a third
of the time of three; all three parts train in tests/test_train.py and the stage-2 fixture."""

import jax
import numpy as np
import pytest

from magjax.cli import main
from magjax.core.config import load_config, to_dataclass
from magjax.data.cache import FeatureCache
from magjax.data.prepare import prepare
from magjax.models.configs import LossWeights, MTAVAEConfig, VAEConfig
from magjax.readers.configs import Beat2DataConfig, PrepareConfig
from magjax.train.metrics import read_metrics
from magjax.train.vae_task import MTAVAETask

ROWS = ("mta_vae", "ma_vae", "mt_vae", "vae", "vqvae")
LOWER_ONLY = ("--config.model.parts=('lower',)", "--devices", "1")  # sharding: tests/test_train.py


@pytest.fixture(scope="module")
def clap_cache(tiny_corpus, tmp_path_factory):
    pytest.importorskip("transformers")
    from magjax.testing.random_models import make_random_clap

    tmp = tmp_path_factory.mktemp("clapcache")
    clap = make_random_clap(tmp / "clap", ["never about people really today"] * 20)
    prepare(Beat2DataConfig(root=str(tiny_corpus)),
            PrepareConfig(features=("motion", "clap"), window=32, stride=16, clap_model=str(clap)), str(tmp / "c"), progress=False)
    return tmp / "c"


@pytest.mark.torch
@pytest.mark.slow
@pytest.mark.parametrize("row", ROWS)
def test_tiny_row_trains_one_step(row, clap_cache, tmp_path):
    work = tmp_path / row
    args = ["train", "vae", "--config", f"configs/mtavae_beat2.py:{row},tiny", "--data", str(clap_cache), "--workdir", str(work),
            "--no-progress", "--config.train.steps=2", "--config.train.log_every=1", "--config.train.eval_every=0", *LOWER_ONLY]
    assert main(args) == 0
    last = read_metrics(str(work / "metrics.jsonl"))[-1]
    assert last["step"] == 2 and np.isfinite(last["loss"])
    assert ("lower/m2a" in last) == (row in ("mta_vae", "ma_vae"))
    assert ("lower/t2m" in last) == (row in ("mta_vae", "mt_vae"))
    assert ("lower/vq" in last) == (row == "vqvae") and ("lower/kl" in last) == (row != "vqvae")
    assert "lower/contact" in last and "lower/trans" in last and not any(k.startswith("upper/") for k in last)


@pytest.mark.parametrize("row", ROWS)
def test_full_size_rows_build(row):
    cfg = load_config(f"configs/mtavae_beat2.py:{row}")
    task = MTAVAETask(to_dataclass(MTAVAEConfig, cfg.model), to_dataclass(LossWeights, cfg.loss))
    batch = {p: np.zeros((2, 64, d), np.float32) for p, d in (("upper", 78), ("hands", 180), ("lower", 61))}
    batch |= {"clap_audio": np.zeros((2, 512), np.float32), "clap_text": np.zeros((2, 512), np.float32)}
    params = jax.eval_shape(task.init_params, jax.random.key(0), batch)
    n = sum(np.prod(x.shape) for x in jax.tree.leaves(params))
    assert cfg.model.vae.width == 256 and cfg.model.vae.layers == 4
    assert 3e6 < n < 3e7, n  # three TCN autoencoders of width 256


@pytest.mark.torch
@pytest.mark.slow
@pytest.mark.parametrize("row", ("mta_vae", "vqvae"))
def test_full_size_row_runs_one_step(row, clap_cache, tmp_path):
    """Paper size (width 256, 4 layers, latent 64 / codebook 256x256), one step of batch 2."""
    args = ["train", "vae", "--config", f"configs/mtavae_beat2.py:{row}", "--data", str(clap_cache), "--workdir",
            str(tmp_path / row), "--no-progress", "--config.train.steps=1", "--config.train.batch_size=2",
            "--config.train.log_every=1", "--config.train.eval_every=0", *LOWER_ONLY]
    assert main(args) == 0
    assert np.isfinite(read_metrics(str(tmp_path / row / "metrics.jsonl"))[-1]["loss"])


def test_variant_needs_its_features(tiny_corpus, tmp_path, capsys):
    prepare(Beat2DataConfig(root=str(tiny_corpus)), PrepareConfig(features=("motion",), window=32, stride=16),
            str(tmp_path / "c"), progress=False)
    code = main(["train", "vae", "--config", "configs/mtavae_beat2.py:mta_vae,tiny", "--data", str(tmp_path / "c"),
                 "--workdir", str(tmp_path / "w"), "--no-progress"])
    assert code == 2
    assert "lacks clap_audio, clap_text; add with: magjax prepare" in capsys.readouterr().err
    assert FeatureCache(tmp_path / "c").features["upper"]["shape"] == [78]


@pytest.mark.slow
def test_cli_continues_a_run_and_writes_tensorboard(tiny_corpus, tmp_path, capsys):
    pytest.importorskip("tensorboardX")
    import subprocess
    import sys

    prepare(Beat2DataConfig(root=str(tiny_corpus)), PrepareConfig(features=("motion",), window=32, stride=16),
            str(tmp_path / "c"), progress=False)
    base = ["--config", "configs/mtavae_beat2.py:vae,tiny", "--data", str(tmp_path / "c"), "--workdir", str(tmp_path / "w"),
            "--no-progress", "--config.train.eval_every=0", "--config.train.log_every=1", "--config.model.parts=('upper',)",
            "--devices", "1"]
    assert main(["train", "vae", *base, "--config.train.steps=2", "--tensorboard"]) == 0
    assert list((tmp_path / "w" / "tensorboard").glob("events.out.tfevents.*"))
    res = subprocess.run([sys.executable, "-m", "magjax", "train", "vae", *base, "--config.train.steps=3"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "step 3 (workdir step 2)" in res.stdout
    assert [r["step"] for r in read_metrics(str(tmp_path / "w" / "metrics.jsonl"))] == [1, 2, 3]


def test_causal_decoder_reads_no_later_token():
    """``causal_decoder``: a decoded frame depends on its own and earlier tokens only (EMAGE's centred decoder
    reads ``layers + 5`` later ones: one per kernel-3 convolution); the parameters are the same, so a
    checkpoint of either converts to the same torch keys."""
    from magjax.models.motion_vae import TCNDecoder

    z = jax.random.normal(jax.random.key(0), (1, 24, 8))
    later = z.at[:, 12:].add(1.0)
    params = None
    for causal, reach in ((True, 0), (False, 8)):  # 8: the input projection, 2 x 2 residual, 2 layers, the output
        dec = TCNDecoder(VAEConfig(width=32, layers=2, latent_dim=8, causal_decoder=causal), 5)
        params = params or dec.init(jax.random.key(1), z)
        assert jax.tree.structure(dec.init(jax.random.key(1), z)) == jax.tree.structure(params)
        diff = np.abs(np.asarray(dec.apply(params, later) - dec.apply(params, z))).max(-1)[0]  # [T]
        assert diff[: 12 - reach].max() == 0 and diff[12 - reach] > 0 and diff[12:].min() > 0
