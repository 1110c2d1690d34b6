"""EMAGE's VQ-VAE checkpoints load into one of magjax's part VAEs. Forward, loss and gradient parity with
the torch twin is ``magjax parity``'s ``vae`` check (tests/test_parity.py)."""

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from magjax.core.errors import ModelFileError  # noqa: E402
from magjax.core.weights import torch_to_flax  # noqa: E402
from magjax.models.configs import VAEConfig
from magjax.models.motion_vae import PartVAE
from magjax.torch_ref import motion_vae as tref  # noqa: E402

pytestmark = pytest.mark.torch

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
