"""HuBERT (Hsu et al. 2021) in Flax: transformers' ``HubertModel`` forward pass, inference only, no torch.

Dimension legend: B batch, S audio samples (16 kHz), N HuBERT frames (stride 320), C conv channels,
D hidden width, L transformer layers.

Parameter names mirror transformers' state_dict keys (``feature_extractor.conv_layers.0.conv.weight``
is ``feature_extractor / conv_layers_0 / conv / kernel``), so ``magjax.models.hubert.hubert_params`` maps a
checkpoint one to one. The positional convolution keeps torch's weight-norm factors as they are stored
(``weight_g`` [1, 1, K], ``weight_v`` [D, D/G, K]) and builds the kernel in the forward pass.

Both encoder variants are covered: post-LN (``do_stable_layer_norm=False``, hubert-base) and pre-LN
(``True``, hubert-large/xlarge); both feature-extractor norms (``group``: GroupNorm on the first conv
only, ``layer``: LayerNorm after every conv). ``__call__`` returns transformers' ``hidden_states``
tuple: L + 1 entries, entry 0 the input of the first layer, entry i the output of layer i.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.errors import ModelFileError
from magjax.core.weights import flax_to_torch, torch_to_flax

#: the activations HuBERT configs name (``feat_extract_activation``, ``hidden_act``), as transformers computes them
ACTIVATIONS = {
    "gelu": lambda x: jax.nn.gelu(x, approximate=False),
    "gelu_new": lambda x: jax.nn.gelu(x, approximate=True),
    "relu": jax.nn.relu,
}


@dataclasses.dataclass(frozen=True)
class HubertConfig:
    """The fields of transformers' ``HubertConfig`` that the forward pass reads."""

    hidden_size: int = 768
    num_hidden_layers: int = 12
    num_attention_heads: int = 12
    intermediate_size: int = 3072
    conv_dim: tuple[int, ...] = (512,) * 7
    conv_kernel: tuple[int, ...] = (10, 3, 3, 3, 3, 2, 2)
    conv_stride: tuple[int, ...] = (5, 2, 2, 2, 2, 2, 2)
    conv_bias: bool = False
    feat_extract_norm: str = "group"
    feat_proj_layer_norm: bool = True
    num_conv_pos_embeddings: int = 128
    num_conv_pos_embedding_groups: int = 16
    do_stable_layer_norm: bool = False
    layer_norm_eps: float = 1e-5
    hidden_act: str = "gelu"
    feat_extract_activation: str = "gelu"

    def __post_init__(self):
        for f in ("conv_dim", "conv_kernel", "conv_stride"):
            object.__setattr__(self, f, tuple(int(v) for v in getattr(self, f)))
        if not len(self.conv_dim) == len(self.conv_kernel) == len(self.conv_stride):
            raise ModelFileError("HuBERT config: conv_dim, conv_kernel and conv_stride differ in length")
        if self.feat_extract_norm not in ("group", "layer"):
            raise ModelFileError(f"HuBERT config: feat_extract_norm {self.feat_extract_norm!r} is not 'group' or 'layer'")
        for act in (self.hidden_act, self.feat_extract_activation):
            if act not in ACTIVATIONS:
                raise ModelFileError(f"HuBERT config: activation {act!r} not supported (use one of {sorted(ACTIVATIONS)})")
        if self.hidden_size % self.num_attention_heads:
            raise ModelFileError("HuBERT config: hidden_size is not a multiple of num_attention_heads")

    @classmethod
    def from_json(cls, path: str) -> HubertConfig:
        """Read a transformers ``config.json`` (a directory or the file itself)."""
        if os.path.isdir(path):
            path = os.path.join(path, "config.json")
        try:
            with open(path) as f:
                raw = json.load(f)
        except (OSError, json.JSONDecodeError) as exc:
            raise ModelFileError(f"{path}: cannot read the HuBERT config ({exc})") from None
        if raw.get("model_type") != "hubert":
            raise ModelFileError(f"{path}: a {raw.get('model_type')!r} config, not HuBERT")
        if raw.get("conv_pos_batch_norm"):
            raise ModelFileError(f"{path}: conv_pos_batch_norm checkpoints are not supported")
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in raw.items() if k in names})

    @property
    def stride(self) -> int:
        """Audio samples per HuBERT frame (320 for the released models)."""
        out = 1
        for s in self.conv_stride:
            out *= s
        return out

    @property
    def receptive_field(self) -> int:
        """Audio samples one HuBERT frame sees (400 for the released models)."""
        field = 1
        for k, s in zip(reversed(self.conv_kernel), reversed(self.conv_stride), strict=True):
            field = (field - 1) * s + k
        return field

    def n_frames(self, n_samples: int) -> int:
        """Frames the feature encoder gives for ``n_samples`` of 16 kHz audio (0 when too short)."""
        n = n_samples
        for k, s in zip(self.conv_kernel, self.conv_stride, strict=True):
            n = (n - k) // s + 1
        return max(n, 0)


class _MaskedChannelNorm(nn.Module):
    """GroupNorm with one group per channel (every channel normalised over time, eps 1e-5, affine), with
    the statistics taken over the valid frames only (``mask`` [B, S'] or None). Params: scale, bias."""

    @nn.compact
    def __call__(self, x, mask):
        c = x.shape[-1]
        scale = self.param("scale", nn.initializers.ones, (c,))
        bias = self.param("bias", nn.initializers.zeros, (c,))
        m = jnp.ones(x.shape[:2], x.dtype) if mask is None else mask.astype(x.dtype)
        count = jnp.maximum(jnp.sum(m, axis=1, keepdims=True), 1.0)[..., None]
        mean = jnp.sum(x * m[..., None], axis=1, keepdims=True) / count
        var = jnp.sum(((x - mean) * m[..., None]) ** 2, axis=1, keepdims=True) / count
        return (x - mean) * jax.lax.rsqrt(var + 1e-5) * scale + bias


class ConvLayer(nn.Module):
    """conv -> (GroupNorm | LayerNorm | nothing) -> activation; [B, S, C_in] -> [B, S', C_out]."""

    cfg: HubertConfig
    index: int
    norm: str  # "group" | "layer" | ""

    @nn.compact
    def __call__(self, x, mask=None):
        """``x`` [B, T, C_in] -> [B, T', conv_dim[index]]: the conv, its norm (group: over time per channel, masked by
        ``mask`` [B, T'] bool; layer; none) and GELU."""
        cfg, i = self.cfg, self.index
        x = nn.Conv(cfg.conv_dim[i], (cfg.conv_kernel[i],), strides=(cfg.conv_stride[i],), padding="VALID",
                    use_bias=cfg.conv_bias, name="conv")(x)
        if self.norm == "group":
            x = _MaskedChannelNorm(name="layer_norm")(x, mask)
        elif self.norm == "layer":
            x = nn.LayerNorm(epsilon=1e-5, use_fast_variance=False, name="layer_norm")(x)
        return ACTIVATIONS[cfg.feat_extract_activation](x)


def _valid_lengths(cfg: HubertConfig, lengths, upto: int):
    """Frames after the first ``upto`` conv layers of inputs with ``lengths`` valid samples ([B] ints)."""
    for k, s in list(zip(cfg.conv_kernel, cfg.conv_stride, strict=True))[:upto]:
        lengths = jnp.maximum((lengths - k) // s + 1, 0)
    return lengths


class FeatureEncoder(nn.Module):
    """HuBERT's convolutional front-end: waveform [B, S] (and valid ``lengths`` [B], which mask GroupNorm's
    statistics) -> conv features [B, N, C] (``ConvLayer`` after ``ConvLayer``; upstream ``feature_extractor``)."""

    cfg: HubertConfig

    @nn.compact
    def __call__(self, audio, lengths=None):
        """Waveforms ``audio`` [B, S] (lengths [B] of the valid samples, or all) -> front-end features [B, T, 512] at 50
        frames/s."""
        x = audio[..., None]
        for i in range(len(self.cfg.conv_dim)):
            norm = self.cfg.feat_extract_norm if (self.cfg.feat_extract_norm == "layer" or i == 0) else ""
            mask = None
            if lengths is not None and norm == "group":
                n_out = (x.shape[1] - self.cfg.conv_kernel[i]) // self.cfg.conv_stride[i] + 1
                mask = jnp.arange(n_out)[None, :] < _valid_lengths(self.cfg, lengths, i + 1)[:, None]
            x = ConvLayer(self.cfg, i, norm, name=f"conv_layers_{i}")(x, mask)
        return x


class FeatureProjection(nn.Module):
    """The conv features into the transformer's width: [B, N, C] -> (LayerNorm where the config has it) -> Dense ->
    [B, N, D] (upstream ``feature_projection``)."""

    cfg: HubertConfig

    @nn.compact
    def __call__(self, x):
        """Front-end features [B, T, 512] -> [B, T, hidden_size] (LayerNorm first when the config has it)."""
        if self.cfg.feat_proj_layer_norm:
            x = nn.LayerNorm(epsilon=self.cfg.layer_norm_eps, use_fast_variance=False, name="layer_norm")(x)
        return nn.Dense(self.cfg.hidden_size, name="projection")(x)


class _WeightNormConv(nn.Module):
    """The positional grouped conv, kernel = g * v / ||v|| (norm over all axes but the kernel axis, as
    torch's ``weight_norm(dim=2)``); 'same' padding with the extra frame of an even kernel removed."""

    cfg: HubertConfig

    @nn.compact
    def __call__(self, x):
        d, k, g = self.cfg.hidden_size, self.cfg.num_conv_pos_embeddings, self.cfg.num_conv_pos_embedding_groups
        v = self.param("weight_v", nn.initializers.normal(0.02), (d, d // g, k))
        gain = self.param("weight_g", nn.initializers.ones, (1, 1, k))
        bias = self.param("bias", nn.initializers.zeros, (d,))
        kernel = gain * v / jnp.sqrt(jnp.sum(v * v, axis=(0, 1), keepdims=True))
        y = jax.lax.conv_general_dilated(x, kernel.transpose(2, 1, 0), window_strides=(1,), padding=[(k // 2, k // 2)],
                                         dimension_numbers=("NWC", "WIO", "NWC"), feature_group_count=g,
                                         precision=jax.lax.Precision.HIGHEST)
        y = y + bias
        if k % 2 == 0:
            y = y[:, :-1]
        return y


class _PosConvEmbed(nn.Module):
    cfg: HubertConfig

    @nn.compact
    def __call__(self, x):
        return ACTIVATIONS[self.cfg.feat_extract_activation](_WeightNormConv(self.cfg, name="conv")(x))


class _Attention(nn.Module):
    cfg: HubertConfig

    @nn.compact
    def __call__(self, x, mask=None):
        b, n, d = x.shape
        h = self.cfg.num_attention_heads
        split = lambda t: t.reshape(b, n, h, d // h).transpose(0, 2, 1, 3)
        q = split(nn.Dense(d, name="q_proj")(x)) * (d // h) ** -0.5
        k = split(nn.Dense(d, name="k_proj")(x))
        v = split(nn.Dense(d, name="v_proj")(x))
        logits = jnp.einsum("bhqd,bhkd->bhqk", q, k)
        if mask is not None:  # padded frames are not attended to
            logits = jnp.where(mask[:, None, None, :], logits, jnp.finfo(logits.dtype).min)
        w = jax.nn.softmax(logits, axis=-1)
        out = jnp.einsum("bhqk,bhkd->bhqd", w, v).transpose(0, 2, 1, 3).reshape(b, n, d)
        return nn.Dense(d, name="out_proj")(out)


class _FeedForward(nn.Module):
    cfg: HubertConfig

    @nn.compact
    def __call__(self, x):
        x = ACTIVATIONS[self.cfg.hidden_act](nn.Dense(self.cfg.intermediate_size, name="intermediate_dense")(x))
        return nn.Dense(self.cfg.hidden_size, name="output_dense")(x)


class _EncoderLayer(nn.Module):
    cfg: HubertConfig

    @nn.compact
    def __call__(self, x, mask=None):
        eps = self.cfg.layer_norm_eps
        ln = lambda name: nn.LayerNorm(epsilon=eps, use_fast_variance=False, name=name)
        if self.cfg.do_stable_layer_norm:  # pre-LN
            x = x + _Attention(self.cfg, name="attention")(ln("layer_norm")(x), mask)
            return x + _FeedForward(self.cfg, name="feed_forward")(ln("final_layer_norm")(x))
        x = ln("layer_norm")(x + _Attention(self.cfg, name="attention")(x, mask))  # post-LN
        return ln("final_layer_norm")(x + _FeedForward(self.cfg, name="feed_forward")(x))


class Encoder(nn.Module):
    """HuBERT's transformer: [B, N, D] (``mask`` [B, N] of valid frames, or None) -> the hidden states after the
    positional conv (and its LayerNorm) and after each of the first ``n_layers`` layers, a list of n_layers + 1 arrays
    [B, N, D], as transformers' ``hidden_states`` (upstream ``encoder``)."""

    cfg: HubertConfig
    n_layers: int

    @nn.compact
    def __call__(self, x, mask=None):
        """``x`` [B, T, hidden], ``mask`` [B, T] bool of valid frames -> the hidden states, one [B, T, hidden] per layer
        and the input's."""
        if mask is not None:  # padded frames are zero before the positional conv, like its own zero padding
            x = x * mask[..., None].astype(x.dtype)
        x = x + _PosConvEmbed(self.cfg, name="pos_conv_embed")(x)
        norm = nn.LayerNorm(epsilon=self.cfg.layer_norm_eps, use_fast_variance=False, name="layer_norm")
        if not self.cfg.do_stable_layer_norm:
            x = norm(x)
        hidden = [x]
        for i in range(self.n_layers):
            x = _EncoderLayer(self.cfg, name=f"layers_{i}")(x, mask)
            hidden.append(x)
        if self.cfg.do_stable_layer_norm and self.n_layers == self.cfg.num_hidden_layers:
            norm(x)  # the final LayerNorm exists in the checkpoint; transformers' hidden_states skip it
        return hidden


class HubertModel(nn.Module):
    """``HubertModel(cfg)(audio [B, S], lengths [B] | None) -> tuple of n_layers + 1 arrays [B, N, D]``
    (transformers' ``hidden_states``, N = cfg.n_frames(S)).

    ``lengths``: valid samples per row when rows are zero-padded to a common (bucketed) S, so one compiled
    shape serves many lengths. The first ``cfg.n_frames(lengths[b])`` frames of row b then equal the
    unpadded computation: the first conv's GroupNorm takes its statistics over valid frames, padded frames
    are zeroed before the positional conv and masked out of attention. (transformers' own
    ``attention_mask`` path differs for GroupNorm models; magjax matches the unpadded forward.)
    ``n_layers`` < L runs only the first layers (cheaper when a middle layer is wanted)."""

    cfg: HubertConfig
    n_layers: int | None = None

    @nn.compact
    def __call__(self, audio, lengths=None):
        """Waveforms ``audio`` [B, S] at 16 kHz, ``lengths`` [B] -> a tuple of ``n_layers`` + 1 hidden states [B, T,
        hidden], as transformers' ``output_hidden_states``."""
        n_layers = self.cfg.num_hidden_layers if self.n_layers is None else self.n_layers
        feats = FeatureEncoder(self.cfg, name="feature_extractor")(audio, lengths)
        x = FeatureProjection(self.cfg, name="feature_projection")(feats)
        mask = None
        if lengths is not None:
            mask = jnp.arange(x.shape[1])[None, :] < _valid_lengths(self.cfg, lengths, len(self.cfg.conv_dim))[:, None]
        return tuple(Encoder(self.cfg, n_layers, name="encoder")(x, mask))


# ---------------------------------------------------------------------------------------------------
# transformers HubertModel state_dicts

_HUBERT_IGNORED = ("masked_spec_embed", "lm_head.", "final_proj.", "label_embs_concat", "projector.", "classifier.")


def hubert_params(state_dict: Mapping, cfg, n_layers: int | None = None) -> dict:
    """A transformers ``HubertModel`` / ``HubertForCTC`` state_dict -> Flax params of
    ``magjax.models.hubert.HubertModel(cfg, n_layers)``. ``hubert.`` prefixes are stripped; weight-norm
    factors are accepted under both torch spellings (``weight_g``/``weight_v`` and
    ``parametrizations.weight.original0/1``); training-only tensors (``masked_spec_embed``, CTC heads)
    are dropped; layers past ``n_layers`` are dropped. Unknown or missing keys raise ModelFileError."""

    n = cfg.num_hidden_layers if n_layers is None else n_layers
    sd = {}
    for key, value in state_dict.items():
        for prefix in ("module.", "hubert."):
            if key.startswith(prefix):
                key = key[len(prefix):]
        if key.startswith(_HUBERT_IGNORED):
            continue
        key = key.replace("conv.parametrizations.weight.original0", "conv.weight_g")
        key = key.replace("conv.parametrizations.weight.original1", "conv.weight_v")
        if key.startswith("encoder.layers.") and int(key.split(".")[2]) >= n:
            continue
        if key.startswith("encoder.layer_norm.") and cfg.do_stable_layer_norm and n < cfg.num_hidden_layers:
            continue
        sd[key] = value
    model = HubertModel(cfg, n)
    expected = jax.eval_shape(model.init, jax.random.key(0), np.zeros((1, cfg.receptive_field), np.float32))["params"]
    return torch_to_flax(sd, expected=expected, strip_prefix="")


def hubert_state_dict(params) -> dict[str, np.ndarray]:
    """Flax HuBERT params -> a state_dict that ``transformers.HubertModel.load_state_dict`` takes
    (weight norm under torch's ``parametrizations`` names; ``masked_spec_embed`` is not included)."""
    out = {}
    for key, value in flax_to_torch(params).items():
        key = key.replace("conv.weight_g", "conv.parametrizations.weight.original0")
        key = key.replace("conv.weight_v", "conv.parametrizations.weight.original1")
        out[key] = value
    return out
