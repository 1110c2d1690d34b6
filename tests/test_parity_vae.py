"""MTA-VAE vs its torch twin (EMAGE key names) at fixed seeds with injected noise, fp32.

Tolerances: 1e-5 for single modules (encoder, decoder, quantiser), 1e-4 for composite results
(loss terms, total loss, gradients).
"""

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from magjax.body.parts import PART_DIMS  # noqa: E402
from magjax.convert import flax_to_torch, torch_to_flax  # noqa: E402
from magjax.errors import ModelFileError  # noqa: E402
from magjax.models.motion_vae import MTAVAE, MTAVAEConfig, PartVAE, VAEConfig  # noqa: E402
from magjax.models.vae_losses import LossWeights, mtavae_loss  # noqa: E402
from magjax.torch_ref import motion_vae as tref  # noqa: E402

pytestmark = pytest.mark.torch

CASES = {
    "mta_vae": VAEConfig(width=32, layers=2, latent_dim=8),
    "vqvae": VAEConfig(width=32, layers=2, quantize=True, variational=False, codebook_size=16),
    "stride4": VAEConfig(width=32, layers=3, latent_dim=8, stride=4),
}


def _setup(vcfg, aligned=True, learn_temperature=False):
    cfg = MTAVAEConfig(vae=vcfg, embed_dim=12, align_audio=aligned, align_text=aligned and not vcfg.quantize,
                       learn_temperature=learn_temperature)
    rng = np.random.default_rng(0)
    b, t = 4, 16
    batch = {p: rng.normal(size=(b, t, PART_DIMS[p])).astype(np.float32) for p in cfg.parts}
    batch["clap_audio"] = rng.normal(size=(b, 12)).astype(np.float32)
    batch["clap_text"] = rng.normal(size=(b, 12)).astype(np.float32)
    noise = None if vcfg.quantize else {p: rng.normal(size=(b, t // vcfg.stride, vcfg.code_dim)).astype(np.float32)
                                        for p in cfg.parts}
    model = MTAVAE(cfg)
    params = model.init(jax.random.key(0), {p: batch[p] for p in cfg.parts}, noise)["params"]
    twin = tref.MTAVAE(cfg)
    twin.load_state_dict({k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}, strict=True)
    return cfg, model, params, twin, batch, noise


def _t(tree):
    return None if tree is None else {k: torch.from_numpy(v) for k, v in tree.items()}


@pytest.mark.parametrize("name", list(CASES))
def test_forward_parity(name):
    cfg, model, params, twin, batch, noise = _setup(CASES[name])
    parts = {p: batch[p] for p in cfg.parts}
    out = model.apply({"params": params}, parts, noise)
    with torch.no_grad():
        ref = twin(_t(parts), _t(noise))
    for p in cfg.parts:
        for key in ("recon", "latent", "mu", "logvar", "z_m"):
            if key in ref[p]:
                np.testing.assert_allclose(np.asarray(out[p][key]), ref[p][key].numpy(), rtol=1e-5, atol=1e-5, err_msg=f"{p}/{key}")
        if "indices" in ref[p]:
            np.testing.assert_array_equal(np.asarray(out[p]["indices"]), ref[p]["indices"].numpy())


def test_encoder_and_decoder_alone():
    vcfg = CASES["mta_vae"]
    vae = PartVAE(vcfg, 61)
    x = np.random.default_rng(1).normal(size=(2, 10, 61)).astype(np.float32)
    params = vae.init(jax.random.key(1), x)["params"]
    twin = tref.PartVAE(vcfg, 61)
    twin.load_state_dict({k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}, strict=True)
    mu, logvar = vae.apply({"params": params}, x, method=PartVAE.encode)
    with torch.no_grad():
        h = twin.encoder(torch.from_numpy(x))
        np.testing.assert_allclose(np.asarray(mu), twin.fc_mu(h).numpy(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(logvar), twin.fc_logvar(h).numpy(), rtol=1e-5, atol=1e-5)
        z = np.asarray(mu)
        np.testing.assert_allclose(np.asarray(vae.apply({"params": params}, z, method=PartVAE.decode)),
                                   twin.decoder(torch.from_numpy(z)).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", list(CASES))
def test_loss_terms_and_gradients(name):
    cfg, model, params, twin, batch, noise = _setup(CASES[name], learn_temperature=True)
    kw = dict(parts=cfg.parts, weights=LossWeights(), align_audio=cfg.align_audio, align_text=cfg.align_text)

    def loss_fn(p):
        return mtavae_loss(model.apply({"params": p}, {k: batch[k] for k in cfg.parts}, noise), batch, **kw)

    (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
    tb = _t(batch)
    ref_loss, ref_terms = tref.mtavae_loss(twin({p: tb[p] for p in cfg.parts}, _t(noise)), tb, **kw)
    ref_loss.backward()
    for k, v in ref_terms.items():
        assert float(terms[k]) == pytest.approx(float(v.detach()), rel=1e-4, abs=1e-6), k
    assert float(loss) == pytest.approx(float(ref_loss.detach()), rel=1e-4)
    ref_grads = torch_to_flax({k: v.grad for k, v in twin.named_parameters()}, expected=params)
    scale = max(float(np.abs(g).max()) for g in jax.tree.leaves(ref_grads))
    for (path, g), r in zip(jax.tree_util.tree_flatten_with_path(grads)[0], jax.tree.leaves(ref_grads)):
        np.testing.assert_allclose(np.asarray(g), r, rtol=1e-4, atol=1e-4 * scale, err_msg=jax.tree_util.keystr(path))


def test_emage_vqvae_state_dict_loads_into_one_part():
    """An EMAGE VQVAEConvZero checkpoint (keys encoder.main.*, quantizer.embedding.weight, decoder.main.*,
    saved with DataParallel's module. prefix) converts into PartVAE(quantize=True) params."""
    vcfg = VAEConfig(width=32, layers=2, quantize=True, variational=False, codebook_size=16)
    emage = tref.PartVAE(vcfg, 78)
    sd = {f"module.{k}": v for k, v in emage.state_dict().items()}
    assert "module.quantizer.embedding.weight" in sd and "module.encoder.main.2.model.0.weight" in sd
    x = np.random.default_rng(2).normal(size=(2, 8, 78)).astype(np.float32)
    expected = PartVAE(vcfg, 78).init(jax.random.key(0), x)["params"]
    params = torch_to_flax(sd, expected=expected)
    out = PartVAE(vcfg, 78).apply({"params": params}, x)
    with torch.no_grad():
        ref = emage(torch.from_numpy(x))
    np.testing.assert_allclose(np.asarray(out["recon"]), ref["recon"].numpy(), rtol=1e-5, atol=1e-5)
    bad = dict(sd)
    bad.pop("module.decoder.main.0.model.0.bias")
    bad["module.decoder.extra.weight"] = torch.zeros(3, 3)
    with pytest.raises(ModelFileError, match=r"unknown keys \['decoder/extra/kernel'\]; missing keys \['decoder/main_0/model_0/bias'\]"):
        torch_to_flax(bad, expected=expected)
