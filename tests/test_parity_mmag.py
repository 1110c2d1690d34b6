"""The fusion block and the MMAG transformer vs their torch twins (timm/MAR key names), fp32,
with injected masks and condition dropout. Composite modules: 1e-4."""

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from magjax.convert import flax_to_torch, torch_to_flax  # noqa: E402
from magjax.masking import training_mask  # noqa: E402
from magjax.models.diffloss import DiffLossConfig  # noqa: E402
from magjax.models.fusion import Fusion, FusionConfig  # noqa: E402
from magjax.models.mar import MMAG, MMAGConfig  # noqa: E402
from magjax.torch_ref import mmag as tref  # noqa: E402

pytestmark = pytest.mark.torch


def _randomise(params, seed):
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    return jax.tree.unflatten(tree, [0.1 * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])


def _inputs(cfg: FusionConfig, b=2, t=12, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(b, t, cfg.low_dim)).astype(np.float32),
            rng.normal(size=(b, t, max(cfg.hubert_dim, 1))).astype(np.float32) if cfg.hubert_dim else None,
            rng.integers(0, cfg.vocab_size, size=(b, t)) if cfg.text else None)


def _t(x):
    return None if x is None else torch.from_numpy(np.array(x))  # a writable copy


@pytest.mark.parametrize("kind,hubert,text", [("hgat", 10, True), ("hgat", 0, False), ("mlp", 10, True)])
def test_fusion_parity(kind, hubert, text):
    cfg = FusionConfig(kind=kind, width=16, low_dim=5, hubert_dim=hubert, text=text, vocab_size=30, text_dim=8, heads=2,
                       local_window=3)
    low, hub, words = _inputs(cfg)
    params = _randomise(Fusion(cfg).init(jax.random.key(0), low, hub, words)["params"], 1)
    twin = tref.Fusion(cfg)
    twin.load_state_dict({k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}, strict=True)
    out = np.asarray(Fusion(cfg).apply({"params": params}, low, hub, words))
    with torch.no_grad():
        ref = twin(_t(low), _t(hub), _t(words)).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
    back = torch_to_flax(twin.state_dict(), expected=params)  # and back again, names and shapes checked
    assert jax.tree.structure(back) == jax.tree.structure(jax.tree.map(np.asarray, params))


@pytest.mark.parametrize("attn_window", [0, 2])
def test_mmag_parity_with_injected_mask_and_dropout(attn_window):
    fusion = FusionConfig(width=16, low_dim=5, hubert_dim=10, text=True, vocab_size=30, text_dim=8, heads=2, local_window=3)
    cfg = MMAGConfig(token_dim=12, length=10, width=24, enc_depth=2, dec_depth=2, heads=3, buffer=3, num_speakers=4,
                     fusion=fusion, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=True), attn_window=attn_window)
    low, hub, words = _inputs(fusion, b=3, t=10)
    rng = np.random.default_rng(1)
    tokens = rng.normal(size=(3, 10, 12)).astype(np.float32)
    mask = np.asarray(training_mask(jax.random.key(3), 3, 10, n_seed=2))
    speaker, drop = np.asarray([0, 3, 1]), np.asarray([False, True, False])
    model = MMAG(cfg)
    params = _randomise(model.init(jax.random.key(0), tokens, mask, low, hub, words, speaker, drop,
                                   method=MMAG.init_all)["params"], 2)
    twin = tref.MMAG(cfg)
    twin.load_state_dict({k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}, strict=True)
    cond = model.apply({"params": params}, low, hub, words, method=MMAG.condition)
    z = np.asarray(model.apply({"params": params}, tokens, mask, cond, speaker, drop))
    with torch.no_grad():
        tcond = twin.condition(_t(low), _t(hub), _t(words))
        tz = twin(_t(tokens), _t(mask), tcond, _t(speaker), _t(drop)).numpy()
    np.testing.assert_allclose(np.asarray(cond), tcond.numpy(), rtol=1e-4, atol=1e-4 * float(np.abs(tcond.numpy()).max()))
    np.testing.assert_allclose(z, tz, rtol=1e-4, atol=1e-4 * np.abs(tz).max())
    n = 30
    x, t = rng.normal(size=(n, 12)).astype(np.float32), rng.integers(0, 1000, size=n)
    out = np.asarray(model.apply({"params": params}, x, t.astype(np.int32), z.reshape(n, -1), method=MMAG.denoise))
    with torch.no_grad():
        tout = twin.denoise(_t(x), _t(t), torch.from_numpy(tz.reshape(n, -1))).numpy()
    np.testing.assert_allclose(out, tout, rtol=1e-4, atol=1e-4 * np.abs(tout).max())
