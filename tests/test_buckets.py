"""Padded batches with masks give, on every real frame, what each sequence gives alone; and a split of
many lengths compiles few shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magjax.core.buckets import bucket_length, map_sequences, pad_stack
from magjax.core.parts import PARTS


def test_bucket_length_and_pad_stack():
    assert [bucket_length(n, 64) for n in (1, 64, 65, 200)] == [64, 64, 128, 256]
    x, m = pad_stack([np.ones((3, 2)), 2 * np.ones((5, 2))], 8, 3)
    assert x.shape == (3, 8, 2) and m.tolist()[0] == [1, 1, 1, 0, 0, 0, 0, 0]
    assert x[1, :5].tolist() == [[2, 2]] * 5 and not x[1, 5:].any()
    assert m[2].sum() == 3 and (x[2] == x[0]).all()  # a filler row repeats a real sequence


def test_map_sequences_keeps_order_and_lengths():
    calls = []

    def fn(x, mask):
        calls.append(x["a"].shape)
        return {"y": x["a"] * 2 * mask[..., None], "z": x["a"][:, ::2]}

    seqs = [{"a": np.full((n, 1), float(n))} for n in (50, 10, 130, 70, 20)]
    out = map_sequences(fn, seqs, batch=2, step=64, out_per_frame=1.0)
    assert [o["y"].shape[0] for o in out] == [50, 10, 130, 70, 20]
    assert all((o["y"] == 2 * s["a"]).all() for o, s in zip(out, seqs, strict=True))
    assert calls == [(2, 64, 1), (2, 128, 1), (2, 192, 1)]  # sorted by length: (10, 20), (50, 70), (130,)
    half = map_sequences(lambda x, m: {"z": x["a"][:, ::2]}, seqs, batch=8, step=64, out_per_frame=0.5)
    assert [o["z"].shape[0] for o in half] == [25, 5, 65, 35, 10]


@pytest.mark.parametrize("stride", [1, pytest.param(4, marks=pytest.mark.slow)])
def test_padded_vae_reconstruction_equals_each_sequence_alone(stride):
    from magjax.models.configs import MTAVAEConfig, VAEConfig
    from magjax.models.motion_vae import MTAVAE
    from magjax.train.vae_task import MTAVAETask
    from magjax.trained.reconstruction import reconstruct_batch, reconstruct_sequences

    parts = ("upper", "lower")
    cfg = MTAVAEConfig(vae=VAEConfig(width=16, layers=2, latent_dim=4, stride=stride), parts=parts, align_audio=False,
                       align_text=False)
    task = MTAVAETask(cfg)
    rng = np.random.default_rng(0)
    params = task.init_params(jax.random.key(0), task.example_batch())
    seqs = [{p: rng.normal(size=(n, PARTS[p].dim)).astype(np.float32) for p in parts} for n in (36, 100, 64, 8)]
    out = reconstruct_sequences(task.cfg, params, seqs)
    for s, o in zip(seqs, out, strict=True):
        alone = task.model.apply({"params": params}, {p: jnp.asarray(s[p])[None] for p in parts}, method=MTAVAE.reconstruct)
        for p in parts:
            assert o[p]["recon"].shape == s[p].shape
            np.testing.assert_allclose(o[p]["recon"], np.asarray(alone[p][0]), atol=1e-5, rtol=1e-5)
    # the padded frames do reach the real ones without the mask: the test above would notice a missing mask
    x, m = pad_stack([s["upper"] for s in seqs[:1]], 64, 1)
    unmasked = task.model.apply({"params": params}, {p: jnp.asarray(pad_stack([seqs[0][p]], 64, 1)[0]) for p in parts},
                                method=MTAVAE.reconstruct)
    assert not np.allclose(np.asarray(unmasked["upper"][0, :36]), out[0]["upper"]["recon"], atol=1e-5)
    assert reconstruct_batch(task.cfg)._cache_size() == 1  # all four in one batch of 8, padded to 128 frames


def test_fgd_features_in_padded_batches_equal_each_sequence_alone():
    from magjax.eval.evaluator import Evaluator
    from magjax.models.configs import FGDConfig
    from magjax.models.fgd_encoder import FGDAutoencoder

    cfg = FGDConfig(grow=(1, 1, 1, 1), length=120)  # EMAGE's topology and GroupNorm, fewer channels
    model = FGDAutoencoder(cfg)
    params = jax.jit(lambda k: model.init(k, jnp.zeros((1, 32, cfg.in_dim))))(jax.random.key(1))["params"]
    ev = Evaluator(params, cfg, "random weights", batch=2, step=128)
    programs = ev._apply._cache_size()  # shared in the process by evaluators of this config: count what this adds
    rng = np.random.default_rng(2)
    seqs = [rng.normal(scale=0.3, size=(n, cfg.in_dim)).astype(np.float32) for n in (70, 200, 150)]
    feats = ev.features(seqs)
    for s, f in zip(seqs, feats, strict=True):
        n = len(s) // 32 * 32
        alone = np.asarray(model.apply({"params": params}, jnp.asarray(s[None, :n]), method=FGDAutoencoder.encode))[0]
        assert f.shape == (n // 16, cfg.length)
        np.testing.assert_allclose(f, alone, atol=1e-5, rtol=1e-4)
    assert ev._apply._cache_size() - programs <= 2  # (64, 128) in 128 frames, (192,) in 256
