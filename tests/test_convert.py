"""`magjax convert` both directions: upstream torch state_dicts <-> magjax Flax params files, outputs unchanged."""

import numpy as np
import pytest

from magjax.cli import main
from magjax.core.weights import load_flax_params
from magjax.models.diffloss import mar_diffloss

torch = pytest.importorskip("torch")
pytestmark = pytest.mark.torch


def _round_trip(tmp_path, kind, src):
    flax_file, back = tmp_path / f"{kind}.safetensors", tmp_path / f"{kind}_back.bin"
    assert main(["convert", "--from", "torch", "--kind", kind, str(src), str(flax_file)]) == 0
    assert main(["convert", "--from", "jax", "--kind", kind, str(flax_file), str(back)]) == 0
    return load_flax_params(str(flax_file)), torch.load(back, weights_only=True)


def test_hubert_round_trip_keeps_outputs(tmp_path):
    transformers = pytest.importorskip("transformers")
    from magjax.models.hubert import HubertConfig, HubertModel
    from magjax.testing.random_models import make_random_hubert

    src = make_random_hubert(tmp_path / "hubert")
    (params, kind), sd = _round_trip(tmp_path, "hubert", src)
    assert kind == "hubert"
    ref_model = transformers.HubertModel.from_pretrained(str(src)).eval()
    model = transformers.HubertModel(ref_model.config).eval()
    missing, unexpected = model.load_state_dict(sd, strict=False)
    assert missing == ["masked_spec_embed"] and unexpected == []
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(1, 5000)).astype(np.float32))
    with torch.no_grad():
        a, b = ref_model(x).last_hidden_state, model(x).last_hidden_state
    assert torch.equal(a, b)
    ours = HubertModel(HubertConfig.from_json(str(src))).apply({"params": params}, x.numpy())[-1]
    assert np.abs(np.asarray(ours) - a.numpy()).max() < 1e-4


def test_mar_diffloss_round_trip(tmp_path):
    from magjax.models.configs import DiffLossConfig
    from magjax.torch_ref.diffloss import SimpleMLPAdaLN

    torch.manual_seed(0)
    net = SimpleMLPAdaLN(DiffLossConfig(token_dim=8, cond_dim=12, width=16, depth=2, learn_sigma=True)).eval()
    for p in net.parameters():  # MAR zero-initialises gates and output: randomise so the comparison can fail
        torch.nn.init.normal_(p, std=0.1)
    upstream = {"net." + k: v for k, v in net.state_dict().items()}
    torch.save(upstream, tmp_path / "diffloss.pth")
    (params, _), sd = _round_trip(tmp_path, "diffloss", tmp_path / "diffloss.pth")
    assert sorted(sd) == sorted(upstream) and all(torch.equal(sd[k], upstream[k]) for k in sd)
    x, c = np.random.default_rng(0).normal(size=(5, 8)).astype(np.float32), np.random.default_rng(1).normal(size=(5, 12)).astype(np.float32)
    t = np.array([0, 10, 200, 500, 999])
    with torch.no_grad():
        ref = net(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(c)).numpy()
    np.testing.assert_allclose(np.asarray(mar_diffloss(sd)(x, t.astype(np.int32), c)), ref, atol=1e-5)


def test_fgd_round_trip_loads_strictly_into_emage_layout(tmp_path):
    from magjax.torch_ref.fgd_encoder import VAESKConv

    torch.manual_seed(0)
    net = VAESKConv().eval()
    torch.save(net.state_dict(), tmp_path / "AESKConv_240_100.bin")
    _, sd = _round_trip(tmp_path, "fgd", tmp_path / "AESKConv_240_100.bin")
    fresh = VAESKConv().eval()
    fresh.load_state_dict(sd, strict=True)
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(1, 32, 330)).astype(np.float32))
    with torch.no_grad():
        assert torch.equal(fresh.map2latent(x), net.map2latent(x))


def test_generic_round_trip_and_errors(tmp_path, capsys):
    from magjax.models.configs import MTAVAEConfig, VAEConfig
    from magjax.torch_ref.motion_vae import MTAVAE

    net = MTAVAE(MTAVAEConfig(vae=VAEConfig(width=16, layers=1, latent_dim=4), align_audio=False, align_text=False))
    torch.save(net.state_dict(), tmp_path / "vae.pt")
    _, sd = _round_trip(tmp_path, "vae", tmp_path / "vae.pt")
    assert sorted(sd) == sorted(net.state_dict()) and all(torch.equal(sd[k], v) for k, v in net.state_dict().items())
    # a Flax params file given as torch, the wrong kind, a corrupt file, overwriting the input
    assert main(["convert", "--from", "torch", "--kind", "vae", str(tmp_path / "vae.safetensors"), str(tmp_path / "x.safetensors")]) == 2
    assert "already magjax Flax params; to get a torch state_dict use --from jax" in capsys.readouterr().err
    assert main(["convert", "--from", "jax", "--kind", "hubert", str(tmp_path / "vae.safetensors"), str(tmp_path / "x.bin")]) == 2
    assert "holds 'vae' params, not 'hubert'; pass --kind vae" in capsys.readouterr().err
    (tmp_path / "bad.bin").write_bytes(b"not a torch file")
    assert main(["convert", "--from", "torch", "--kind", "generic", str(tmp_path / "bad.bin"), str(tmp_path / "y.safetensors")]) == 2
    assert "bad.bin: not a readable torch state_dict" in capsys.readouterr().err
    assert not (tmp_path / "y.safetensors").exists()
    assert main(["convert", "--from", "torch", "--kind", "vae", str(tmp_path / "vae.pt"), str(tmp_path / "vae.pt")]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
