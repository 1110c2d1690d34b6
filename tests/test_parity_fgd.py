"""EMAGE's FGD evaluator (AESKConv_240_100) at full size: its topology, its released state_dict's layout
converted both ways and strictly loaded, compared with ``magjax parity``'s rule and tolerance."""

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from magjax.core.errors import ModelFileError
from magjax.core.weights import flax_to_torch
from magjax.models.configs import FGDConfig
from magjax.models.fgd_encoder import FGDAutoencoder, emage_fgd_encoder, encoder_topology
from magjax.torch_ref import parity
from magjax.torch_ref.fgd_encoder import VAESKConv


def _twin(seed=0):
    torch.manual_seed(seed)
    net = VAESKConv().eval()
    with torch.no_grad():  # non-trivial GroupNorm affine and biases
        for name, p in net.named_parameters():
            if p.requires_grad and (name.endswith("bias") or "residual.1" in name):
                p.add_(0.1 * torch.randn_like(p))
    return net


def test_topology_is_emages():
    """55 -> 35 -> 20 -> 20 -> 20 edges, channels per edge 6, 6, 6, 12, 12: 240 features (beat2_emage.md section 5;
    the masks and pooling were also checked once against EMAGE's skeleton.py, see magjax/models/fgd_encoder.py)."""
    topo = encoder_topology(FGDConfig())
    assert [len(t.edges) for t in topo] == [55, 35, 20, 20] and len(topo[-1].groups) == 20
    assert [t.c_out for t in topo] == [6, 6, 12, 12]
    assert [t.pooled for t in topo] == [True, True, False, False]
    assert topo[0].neighbours[0] == (0, 1, 2, 3, 4, 5, 6)  # the root's edge: hips, spine and their children within 2


def test_emage_state_dict_converts_and_matches():
    net = _twin()
    sd = {f"module.{k}": v for k, v in net.state_dict().items()}  # as saved from DataParallel
    f = emage_fgd_encoder(sd)
    x = np.random.default_rng(0).normal(size=(2, 64, 330)).astype(np.float32)
    feats = np.asarray(f(x))
    assert feats.shape == (2, 4, 240)
    with torch.no_grad():
        ref = net.map2latent(torch.from_numpy(x)).numpy()
        rec = net(torch.from_numpy(x)).numpy()
    assert parity._compare("features", feats, ref, parity.TOL_COMPOSITE).ok
    ours = jax.jit(FGDAutoencoder().apply)({"params": f.params}, x)
    assert parity._compare("reconstruction", ours, rec, parity.TOL_COMPOSITE).ok


def test_flax_params_load_into_the_twin_strictly():
    params = jax.jit(FGDAutoencoder().init)(jax.random.key(1), np.zeros((1, 32, 330), np.float32))["params"]
    net = VAESKConv()
    sd = {k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}
    fixed = {k: v for k, v in net.state_dict().items() if k.endswith(".mask") or k.endswith("common.0.weight")}
    net.load_state_dict({**sd, **fixed}, strict=True)
    x = np.random.default_rng(2).normal(size=(1, 32, 330)).astype(np.float32)
    with torch.no_grad():
        ref = net.map2latent(torch.from_numpy(x)).numpy()
    ours = np.asarray(jax.jit(FGDAutoencoder().apply, static_argnames="method")({"params": params}, x, method=FGDAutoencoder.encode))
    assert parity._compare("features", ours, ref, parity.TOL_COMPOSITE).ok
    # the Flax init keeps weights outside the mask at zero, as EMAGE's reset_parameters does
    k = np.asarray(params["encoder"]["layers_0_0"]["residual_0"]["kernel"])
    assert np.all(k[encoder_topology(FGDConfig())[0].conv_mask(4) == 0] == 0)


def test_wrong_state_dicts_are_named():
    sd = _twin().state_dict()
    with pytest.raises(ModelFileError, match="not an EMAGE FGD evaluator"):
        emage_fgd_encoder({"weight": np.zeros(3)})
    bad = dict(sd)
    bad["encoder.layers.1.0.residual.0.mask"] = torch.ones_like(bad["encoder.layers.1.0.residual.0.mask"])
    with pytest.raises(ModelFileError, match="encoder.layers.1.0.residual.0.mask differs"):
        emage_fgd_encoder(bad)
    parents = list(range(-1, 54))  # a chain: another tree, other masks
    with pytest.raises(ModelFileError, match="differs|missing|does not fit"):
        emage_fgd_encoder(sd, parents)
