"""``magjax.trained``: the trained model as one typed value, loaded from a workdir without the training
machinery, and the same value a training run gives."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest

#: run in a fresh interpreter: what importing the inference rooms, or running ``magjax generate``, loads
PROBE = """
import json, sys
{body}
mods = sorted(m for m in sys.modules if m == "optax" or m.startswith("optax.") or m.startswith("magjax."))
print(json.dumps(mods))
"""


def _loaded(body: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE.format(body=body)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _training(mods: list[str]) -> list[str]:
    return [m for m in mods if m.split(".")[0] == "optax" or m == "magjax.train" or m.startswith("magjax.train.")]


def test_inference_rooms_import_no_training_code():
    mods = _loaded("import magjax.generation.files, magjax.generation.stream, magjax.generation.hints, magjax.web.server, "
                   "magjax.web.studio, magjax.trained.load, magjax.eval.evaluate")
    assert "magjax.generation.sampling" in mods and "magjax.trained.model" in mods  # the probe sees what was imported
    assert _training(mods) == [], _training(mods)


def test_magjax_generate_runs_without_training_code(stage2, tiny_corpus, tmp_path):
    wav = next((tiny_corpus / "wave16k").glob("*.wav"))
    body = (f"from magjax.cli import main\nrc = main(['generate', '--checkpoint', {str(stage2 / 'mmag')!r}, '--audio', {str(wav)!r}, "
            f"'--out', {str(tmp_path / 'out.npz')!r}, '--no-progress', '--num-iter', '2', '--steps', '5'])\nassert rc == 0, rc")
    mods = _loaded(body)
    assert (tmp_path / "out.npz").exists() and "magjax.generation.generator" in mods
    assert _training(mods) == [], _training(mods)


def test_the_loaded_model_is_the_training_runs(stage2):
    """``load_model`` (no task built) gives what the training run's ``Run.gesture_model`` gives: the same
    configs, params of both stages, normalisations, features and speakers."""
    from magjax.train.runs import load_run
    from magjax.trained.load import load_model

    loaded, run = load_model(str(stage2 / "mmag")), load_run(str(stage2 / "mmag")).gesture_model()
    assert loaded.cfg == run.cfg and loaded.codec.cfg == run.codec.cfg
    assert (loaded.seed_frames, loaded.diffusion_steps, loaded.schedule) == (run.seed_frames, run.diffusion_steps, run.schedule)
    for a, b in ((loaded.params, run.params), (loaded.codec.params, run.codec.params)):
        assert jax.tree.structure(a) == jax.tree.structure(b)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for k in ("latent_shift", "latent_scale"):
        np.testing.assert_array_equal(getattr(loaded.codec, k), getattr(run.codec, k))
    for k in ("feature_shift", "feature_scale"):
        np.testing.assert_array_equal(getattr(loaded.features, k), getattr(run.features, k))
    assert loaded.features.mfcc_dim == run.features.mfcc_dim and loaded.features.hubert == run.features.hubert
    assert loaded.features.vocab.words == run.features.vocab.words and loaded.speakers == run.speakers
    assert loaded.codec.token_dim == loaded.cfg.token_dim and loaded.codec.context > 0
    assert np.any(loaded.codec.latent_shift != 0) and np.any(loaded.features.feature_scale != 1)  # recorded, not defaults


def test_load_model_names_what_is_wrong(stage2, tmp_path):
    from magjax.core.errors import ModelFileError
    from magjax.trained.load import load_model

    with pytest.raises(ModelFileError, match="a 'mtavae' checkpoint; generation needs a stage-2"):
        load_model(str(stage2 / "vae"))
    with pytest.raises(ModelFileError, match="checkpoint directory not found"):
        load_model(str(tmp_path / "nowhere"))
    # the run keeps what it read of its cache: it loads with the cache gone; a run that kept none of it says where
    # it looked for the cache
    moved = tmp_path / "mmag"
    shutil.copytree(stage2 / "mmag", moved)
    for step in (p for p in (moved / "checkpoints").iterdir() if p.name.isdigit()):
        meta_file = step / "meta" / "metadata"  # orbax's JsonSave of the run's metadata
        meta = json.loads(meta_file.read_text())
        meta["cache"] = str(tmp_path / "gone")
        meta_file.write_text(json.dumps(meta))
    alone = load_model(str(moved))
    assert alone.speakers == load_model(str(stage2 / "mmag")).speakers and alone.features.vocab is not None
    for step in (p for p in (moved / "checkpoints").iterdir() if p.name.isdigit()):
        meta_file = step / "meta" / "metadata"
        meta = json.loads(meta_file.read_text())
        for k in ("features", "speakers", "vocab"):
            del meta["config"]["effective"][k]
        meta_file.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="the feature cache it was trained on is not at"):
        load_model(str(moved))


def test_fusion_inputs_standardise_the_low_level_features():
    """Training and generation feed MMAG the same inputs: MFCC then onset / amplitude, each channel shifted and
    scaled by the run's statistics; HuBERT and word ids as they come (None when absent)."""
    from magjax.trained.model import fusion_inputs

    batch = {"mfcc": np.array([[[1.0, 2.0, 3.0]]]), "onset_amp": np.array([[[4.0, 5.0]]])}
    low, hubert, words = fusion_inputs(batch, {"feature_shift": np.arange(5.0), "feature_scale": np.full(5, 2.0)})
    np.testing.assert_allclose(np.asarray(low), [[[2.0, 2.0, 2.0, 2.0, 2.0]]])
    assert hubert is None and words is None
