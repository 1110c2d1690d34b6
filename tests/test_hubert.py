"""magjax's Flax HuBERT against transformers' torch HubertModel, its converters and its feature backend.

Forwards run jitted: one compiled program per input shape, where eager calls compile every operation."""

import jax
import numpy as np
import pytest

from magjax.core.errors import ModelFileError
from magjax.core.weights import read_state_dict
from magjax.models.hubert import HubertConfig, HubertModel, hubert_params, hubert_state_dict

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")
pytestmark = pytest.mark.torch

TINY = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=37, conv_dim=(16,) * 7,
            num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=2)


def _torch_model(**overrides):
    torch.manual_seed(0)
    return transformers.HubertModel(transformers.HubertConfig(**{**TINY, **overrides})).eval()


def _reference(model, x):
    with torch.no_grad():
        return [h.numpy() for h in model(torch.from_numpy(x), output_hidden_states=True).hidden_states]


def _max_err(a, b):
    return max(float(np.abs(np.asarray(u) - v).max()) for u, v in zip(a, b, strict=True))


# post-LN with GroupNorm on the first conv (hubert-base) and pre-LN with LayerNorm convs + conv bias (large)
VARIANTS = [dict(), dict(do_stable_layer_norm=True, feat_extract_norm="layer", conv_bias=True, num_conv_pos_embeddings=15)]


@pytest.mark.parametrize("overrides", VARIANTS, ids=["base-layout", "large-layout"])
def test_hidden_states_match_transformers(tmp_path, overrides):
    model = _torch_model(**overrides)
    model.save_pretrained(tmp_path)
    cfg = HubertConfig.from_json(str(tmp_path))
    x = np.random.default_rng(0).normal(size=(2, 7000)).astype(np.float32)
    ref = _reference(model, x)
    params = hubert_params(read_state_dict(str(tmp_path)), cfg)
    apply = jax.jit(HubertModel(cfg).apply)
    out = apply({"params": params}, x)
    assert len(out) == len(ref) == 3 and out[0].shape == ref[0].shape == (2, cfg.n_frames(7000), 32)
    assert _max_err(out, ref) < 1e-4
    # running only the first layer gives the same first hidden states from a pruned params tree
    out1 = jax.jit(HubertModel(cfg, 1).apply)({"params": hubert_params(read_state_dict(str(tmp_path)), cfg, n_layers=1)}, x)
    assert len(out1) == 2 and _max_err(out1, ref[:2]) < 1e-4
    # rows zero-padded to one bucketed width with their lengths: the valid frames equal the unpadded forward
    padded = np.zeros((2, 9600), np.float32)
    padded[0, :7000], padded[1, :5200] = x[0], x[1, :5200]
    outp = apply({"params": params}, padded, np.array([7000, 5200]))
    short = _reference(model, x[1:, :5200])
    n0, n1 = cfg.n_frames(7000), cfg.n_frames(5200)
    assert max(float(np.abs(np.asarray(o)[0, :n0] - r[0]).max()) for o, r in zip(outp, ref, strict=True)) < 1e-4
    assert max(float(np.abs(np.asarray(o)[1, :n1] - r[0]).max()) for o, r in zip(outp, short, strict=True)) < 1e-4
    # a wrong weight changes the output (the comparison can fail)
    ff = params["encoder"]["layers_1"]["feed_forward"]["intermediate_dense"]
    ff["kernel"] = ff["kernel"] * 1.1
    assert np.abs(np.asarray(apply({"params": params}, x)[2]) - ref[2]).max() > 1e-3


def test_round_trip_to_torch_and_old_weight_norm_names(tmp_path):
    model = _torch_model()
    cfg = HubertConfig(**{**TINY, "conv_dim": (16,) * 7})
    x = np.random.default_rng(1).normal(size=(1, 4000)).astype(np.float32)
    ref = _reference(model, x)
    params = hubert_params(model.state_dict(), cfg)
    back = _torch_model()
    for p in back.parameters():
        torch.nn.init.zeros_(p) if p.ndim == 1 else None
    missing, unexpected = back.load_state_dict({k: torch.from_numpy(v) for k, v in hubert_state_dict(params).items()}, strict=False)
    assert missing == ["masked_spec_embed"] and unexpected == []
    assert _max_err(_reference(back, x), ref) == 0.0
    # a fairseq-era .bin (weight_g / weight_v names, HubertForCTC's "hubert." prefix) loads with weights_only
    old = lambda k: ("hubert." + k).replace("parametrizations.weight.original0", "weight_g").replace(
        "parametrizations.weight.original1", "weight_v")
    sd = {old(k): v for k, v in model.state_dict().items()}
    torch.save(sd, tmp_path / "pytorch_model.bin")
    out = jax.jit(HubertModel(cfg).apply)({"params": hubert_params(read_state_dict(str(tmp_path / "pytorch_model.bin")), cfg)}, x)
    assert _max_err(out, ref) < 1e-4


def test_bad_checkpoints_are_named(tmp_path):
    model = _torch_model()
    cfg = HubertConfig(**TINY)
    sd = dict(model.state_dict())
    sd["encoder.layers.0.extra.weight"] = sd.pop("encoder.layers.0.attention.q_proj.weight")
    with pytest.raises(ModelFileError, match=r"unknown keys.*extra.*missing keys.*q_proj"):
        hubert_params(sd, cfg)
    (tmp_path / "model.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{broken")
    with pytest.raises(ModelFileError, match="corrupt or truncated safetensors"):
        read_state_dict(str(tmp_path))
    with pytest.raises(ModelFileError, match="not HuBERT"):
        (tmp_path / "config.json").write_text('{"model_type": "wav2vec2"}')
        HubertConfig.from_json(str(tmp_path))


def test_feature_backends_agree(tmp_path):
    from magjax.features.hubert import HubertFeatures
    from magjax.testing.random_models import make_random_hubert

    path = str(make_random_hubert(tmp_path / "hubert"))
    audio = np.random.default_rng(0).normal(scale=0.1, size=16000 * 7).astype(np.float32)
    flax_ext = HubertFeatures(path, layer=1, chunk_seconds=3.0, batch_size=2)
    torch_ext = HubertFeatures(path, layer=1, chunk_seconds=3.0, batch_size=2, backend="torch")
    assert flax_ext.provenance["weights_sha256"] == torch_ext.provenance["weights_sha256"]
    a, b = flax_ext(audio, 7 * 30), torch_ext(audio, 7 * 30)
    assert a.shape == b.shape == (210, 32) and np.abs(a - b).max() < 1e-4


def test_padding_width_does_not_change_features(tmp_path):
    """A caller's input width (the live chunks' one shape) gives the bucketed features; a longer input than
    the width falls back to the buckets."""
    from magjax.features.hubert import HubertFeatures
    from magjax.testing.random_models import make_random_hubert

    ext = HubertFeatures(str(make_random_hubert(tmp_path / "hubert")), layer=2)
    audio = np.random.default_rng(1).normal(scale=0.1, size=16000 * 3 + 123).astype(np.float32)
    for n in (len(audio), 16000 + 7):
        ref = ext(audio[:n], n * 30 // 16000)
        for width in (n, 16000 * 4, 640):
            assert np.abs(ext(audio[:n], n * 30 // 16000, width=width) - ref).max() < 1e-5


@pytest.mark.slow
def test_base_size_random_weights_match_transformers():
    """hubert-base-ls960's shapes (94.4 M parameters, 12 layers) with random weights, 1 s of audio."""
    torch.manual_seed(0)
    tconf = transformers.HubertConfig()
    model = transformers.HubertModel(tconf).eval()
    cfg = HubertConfig(**{f: getattr(tconf, f) for f in HubertConfig.__dataclass_fields__})
    x = np.random.default_rng(0).normal(size=(1, 16000)).astype(np.float32)
    ref = _reference(model, x)
    out = jax.jit(HubertModel(cfg).apply)({"params": hubert_params(model.state_dict(), cfg)}, x)
    assert len(out) == 13 and out[-1].shape == (1, 49, 768)
    assert _max_err(out, ref) < 1e-4
