"""HuBERT over a live stream: the convolutional front-end once per audio sample, the transformer over a bounded context.

A live chunk (``FeatureGrid.live``: a hop of new audio, context before it, the right context after) computed as an
offline chunk is runs HuBERT's seven-layer convolutional front-end over the chunk's whole context again at every hop.
``LiveHubert`` instead keeps the stream's front-end frames (HuBERT's 320-sample grid from the stream's first sample;
frame j sees samples ``320 j .. 320 j + 399``) and computes each once, when its samples have arrived; per chunk only the
transformer runs, over the frames of the ``context`` seconds before the chunk, the chunk and its right context.

Normalisation. The front-end's first layer normalises every channel over time (GroupNorm with one group per channel,
the released base models) and ``do_normalize`` checkpoints normalise the waveform first; offline both take the
statistics of the segment at hand (a ``HubertFeatures`` chunk, up to 30 s). Here both take the statistics of the
stream so far (running sums, in float64), fixed for a frame once it is computed. With GroupNorm after a bias-free
first convolution the waveform's normalisation folds into the channel statistics exactly
(``conv((x - m) / s) = (conv(x) - m sum(w)) / s``), so it enters through GroupNorm's epsilon only. Models with a
LayerNorm front-end (``feat_extract_norm="layer"``, the large ones) normalise per frame; their waveform is normalised
with the running statistics before the front-end.

Shapes: the front-end runs on the new samples zero-padded to a multiple of ``SAMPLE_BUCKET`` samples, the transformer
on its frames padded (masked) to a multiple of ``FRAME_BUCKET`` frames: a few compiled programs per stream layout.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import numpy as np
from flax import linen as nn

from magjax.core.conventions import FPS, SAMPLE_RATE, SAMPLES_PER_FRAME
from magjax.features.audio import resample_to_frames
from magjax.models.hubert import ACTIVATIONS, ConvLayer, Encoder, FeatureEncoder, FeatureProjection, HubertConfig


class _FrontEndAfterFirst(nn.Module):
    """The front-end from the first conv's output on: ``(conv0 [B, S0, C], mean [C], inv_std [C]) -> [B, N, C]``
    (GroupNorm with the given statistics, then layers 1..6); parameter names as ``HubertModel``'s feature extractor."""

    cfg: HubertConfig

    @nn.compact
    def __call__(self, conv0, mean, inv_std):
        cfg = self.cfg
        scale = self.param("conv_layers_0_scale", nn.initializers.ones, (cfg.conv_dim[0],))
        bias = self.param("conv_layers_0_bias", nn.initializers.zeros, (cfg.conv_dim[0],))
        x = ACTIVATIONS[cfg.feat_extract_activation]((conv0 - mean) * inv_std * scale + bias)
        for i in range(1, len(cfg.conv_dim)):
            x = ConvLayer(cfg, i, "", name=f"conv_layers_{i}")(x)
        return x


class _Transformer(nn.Module):
    """``(front-end frames [B, N, C], mask [B, N]) -> hidden state of layer n_layers [B, N, D]``."""

    cfg: HubertConfig
    n_layers: int

    @nn.compact
    def __call__(self, feats, mask):
        x = FeatureProjection(self.cfg, name="feature_projection")(feats)
        return Encoder(self.cfg, self.n_layers, name="encoder")(x, mask)[self.n_layers]


class _Programs(NamedTuple):
    """The jitted pieces of one ``HubertFeatures``' live forward (shared by its streams: compiled once), params first."""

    params: dict
    conv0: object  # (params, audio [1, S]) -> the first conv's output [1, S0, C], before its GroupNorm
    after: object  # (params, conv0 [1, S0, C], mean [C], inv_std [C]) -> front-end frames [1, N, C]
    front: object  # (params, audio [1, S]) -> front-end frames [1, N, C] (a LayerNorm front-end)
    head: object  # (params, frames [1, N, C], mask [1, N]) -> the layer's hidden states [1, N, D]


@functools.lru_cache(maxsize=8)
def _jitted(cfg, layer: int) -> tuple:
    """``(conv0, after, front, head)`` of ``_Programs`` for a HuBERT of config ``cfg`` up to ``layer``: shared in this
    process by every extractor of that config (the params are an argument), so a run loaded again traces nothing."""
    conv0 = after = front = None
    if cfg.feat_extract_norm == "group":
        conv = nn.Conv(cfg.conv_dim[0], (cfg.conv_kernel[0],), strides=(cfg.conv_stride[0],), padding="VALID",
                       use_bias=cfg.conv_bias)
        conv0 = jax.jit(lambda q, x: conv.apply({"params": q["conv0"]}, x[..., None]))
        after_module = _FrontEndAfterFirst(cfg)
        after = jax.jit(lambda q, c0, m, s: after_module.apply({"params": q["after"]}, c0, m, s))
    else:
        encoder = FeatureEncoder(cfg)
        front = jax.jit(lambda q, x: encoder.apply({"params": q["front"]}, x))
    head_module = _Transformer(cfg, layer)
    head = jax.jit(lambda q, x, m: head_module.apply({"params": q["head"]}, x, m))
    return conv0, after, front, head


def _programs(features) -> _Programs:
    """``features``' live programs, made on first use and kept on it (every stream of a Generator shares them)."""
    if getattr(features, "_live_programs", None) is None:
        p = features.params
        fe = p["feature_extractor"]
        params = {"head": {k: v for k, v in p.items() if k != "feature_extractor"}, "front": fe}
        if features.config.feat_extract_norm == "group":
            first = fe["conv_layers_0"]
            rest = {k: v for k, v in fe.items() if k != "conv_layers_0"}
            rest["conv_layers_0_scale"], rest["conv_layers_0_bias"] = first["layer_norm"]["scale"], first["layer_norm"]["bias"]
            params.update(conv0=first["conv"], after=rest)
        features._live_programs = _Programs(params, *_jitted(features.config, features.layer))
    return features._live_programs


class LiveHubert:
    """``LiveHubert(features, context)(seg, a_frame, b_frame, f0, f1) -> [f1 - f0, D]``: the HuBERT features of
    motion frames f0..f1-1 of one stream, called chunk by chunk in order (``FeatureChunker``'s extract for the
    ``hubert`` group). ``seg``: the stream's audio of frames a_frame..b_frame-1 (16 kHz); consecutive calls' segments
    overlap or touch (the samples between them are taken once).

    Args:
      features: a ``HubertFeatures`` with the Flax backend (its weights, layer and normalisation).
      context: seconds of frames before a chunk that its transformer pass sees.
    """

    SAMPLE_BUCKET = 3200  # 0.2 s
    FRAME_BUCKET = 5  # 0.1 s of HuBERT frames (a steady chunk: its context and one hop, the same count every time)

    def __init__(self, features, context: float):
        if features.backend != "flax":
            raise ValueError("live HuBERT chunks need the flax HuBERT backend")
        if context < 0:
            raise ValueError(f"the HuBERT context must be >= 0 seconds, got {context}")
        cfg, self.cfg = features.config, features.config
        self.context = float(context)
        self.stride, self.field = cfg.stride, cfg.receptive_field
        self.k0, self.s0 = cfg.conv_kernel[0], cfg.conv_stride[0]
        self.group = cfg.feat_extract_norm == "group"
        self.normalize = features.normalize
        self._programs = _programs(features)
        self.dim = features.dim
        c = cfg.conv_dim[0]
        self.seen = 0  # samples of the stream taken in
        self.tail = np.zeros(0, np.float32)  # samples from next_frame * stride to seen
        self.next_frame = 0  # the next front-end frame to compute
        self.first_frame = 0  # the stream frame of feats[0]
        self.feats = np.zeros((0, cfg.conv_dim[-1]), np.float32)
        self.wave = np.zeros(3)  # count, sum, sum of squares of the samples
        self.c0 = (0, np.zeros(c), np.zeros(c))  # count, sums, sums of squares of the first conv's frames
        self.c0_counted = 0  # first-conv frames of the stream already in those sums

    # ------------------------------------------------------------------ front-end
    def _padded(self, x: np.ndarray) -> np.ndarray:
        width = max(1, -(-len(x) // self.SAMPLE_BUCKET)) * self.SAMPLE_BUCKET
        out = np.zeros((1, width), np.float32)
        out[0, : len(x)] = x
        return out

    def _wave_stats(self) -> tuple[float, float]:
        n, s, q = self.wave
        mean = s / max(n, 1)
        return mean, max(q / max(n, 1) - mean * mean, 0.0)

    def _take(self, seg: np.ndarray, a: int) -> None:
        """Take the samples of ``seg`` (stream samples a..) not taken yet; compute the front-end frames they complete."""
        if a > self.seen:
            raise ValueError(f"live HuBERT chunks must overlap or touch: this one starts at sample {a}, the stream "
                             f"so far ends at {self.seen}")
        new = np.asarray(seg[self.seen - a:], np.float32)
        if not len(new):
            return
        self.tail = np.concatenate([self.tail, new])
        self.seen += len(new)
        x64 = new.astype(np.float64)
        self.wave += (len(new), x64.sum(), (x64 * x64).sum())
        last = (self.seen - self.field) // self.stride  # the last frame whose samples have all arrived
        if last < self.next_frame:
            return
        n_frames = last - self.next_frame + 1
        x = self.tail[: (n_frames - 1) * self.stride + self.field]
        if self.group:
            # the first conv over every sample held (its statistics count each of the stream's first-conv frames
            # once, as the offline segment's count all of its own); the frames' layers 1..6 over x's
            raw = np.asarray(self._programs.conv0(self._programs.params, self._padded(self.tail)))[0]
            n_all = (len(self.tail) - self.k0) // self.s0 + 1
            start0 = self.next_frame * self.stride // self.s0  # the stream's first-conv frame of raw[0]
            fresh = raw[max(0, self.c0_counted - start0): n_all].astype(np.float64)
            count, sums, squares = self.c0
            self.c0 = (count + len(fresh), sums + fresh.sum(0), squares + (fresh * fresh).sum(0))
            self.c0_counted = max(self.c0_counted, start0 + n_all)
            raw = raw[: (len(x) - self.k0) // self.s0 + 1]
            count, sums, squares = self.c0
            mean = sums / count
            var = np.maximum(squares / count - mean * mean, 0.0)
            # the waveform's normalisation, folded into the channel statistics: only GroupNorm's epsilon sees it
            eps = 1e-5 * (self._wave_stats()[1] + 1e-7 if self.normalize else 1.0)
            inv_std = (1.0 / np.sqrt(var + eps)).astype(np.float32)
            out = np.asarray(self._programs.after(self._programs.params, raw[None], mean.astype(np.float32), inv_std))[0]
        else:
            if self.normalize:
                mean, var = self._wave_stats()
                x = ((x - mean) / np.sqrt(var + 1e-7)).astype(np.float32)
            out = np.asarray(self._programs.front(self._programs.params, self._padded(x)))[0]
        self.feats = np.concatenate([self.feats, out[:n_frames]])
        self.next_frame += n_frames
        self.tail = self.tail[n_frames * self.stride:]

    # ------------------------------------------------------------------ per chunk
    def __call__(self, seg: np.ndarray, a_frame: int, b_frame: int, f0: int, f1: int) -> np.ndarray:
        """The next chunk: ``seg`` the stream's audio of frames a_frame..b_frame - 1 -> features of frames f0..f1 - 1
        [f1 - f0, D]."""
        self._take(seg, int(round(a_frame * SAMPLES_PER_FRAME)))
        # the frames whose centre is at most ``context`` before the chunk's first frame
        centre0 = f0 / FPS * SAMPLE_RATE - self.context * SAMPLE_RATE - self.field / 2
        j0 = max(self.first_frame, int(np.ceil(centre0 / self.stride)))
        j1 = self.next_frame
        if j1 <= j0:
            return np.zeros((f1 - f0, self.dim), np.float32)
        x = self.feats[j0 - self.first_frame: j1 - self.first_frame]
        n = len(x)
        width = -(-n // self.FRAME_BUCKET) * self.FRAME_BUCKET
        padded = np.zeros((1, width, x.shape[1]), np.float32)
        padded[0, :n] = x
        mask = (np.arange(width) < n)[None]
        hidden = np.asarray(self._programs.head(self._programs.params, padded, mask))[0, :n]
        times = (np.arange(j0, j1) * self.stride + self.field / 2) / SAMPLE_RATE - f0 / FPS
        self.feats, self.first_frame = self.feats[j0 - self.first_frame:], j0  # later chunks start no earlier
        return resample_to_frames(hidden, times, f1 - f0)
