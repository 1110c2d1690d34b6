"""``GestureModel``: a trained MAG model as one frozen value, and ``MotionCodec``, its stage-1 part.

    GestureModel
      cfg, params            the stage-2 transformer (``MMAGConfig``, its EMA params)
      seed_frames            tokens each window takes from the one before
      diffusion_steps, schedule   the diffusion the head was trained with (sampling respaces it)
      codec: MotionCodec     the frozen part VAEs: part vectors <-> tokens (normalised latent means)
      features: FeatureSpec  what the audio (and text) features are and how the fusion block sees them
      speakers: SpeakerSet   the speaker ids and names of the training corpus

Both ``magjax.train`` (``MMAGTask`` holds a codec) and ``magjax.generation`` / ``magjax.eval`` /
``magjax.web`` build on these; nothing here imports training code.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.parts import PartSpec
from magjax.features.text import Vocabulary
from magjax.models.configs import MMAGConfig, MTAVAEConfig
from magjax.models.mar import MMAG
from magjax.models.motion_vae import MTAVAE
from magjax.readers.speakers import SpeakerSet

NORM_KEYS = ("latent_shift", "latent_scale", "feature_shift", "feature_scale")


def per_dim(value, dim: int, name: str) -> np.ndarray:
    """``value`` (a float or [dim]) as a float32 [dim] vector; another shape is a ``ValueError`` naming ``name``."""
    a = np.asarray(value, np.float32)
    if a.ndim == 0:
        return np.full((dim,), a, np.float32)
    if a.shape != (dim,):
        raise ValueError(f"{name} has shape {a.shape}, expected a float or [{dim}]")
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class MotionCodec:
    """The frozen stage-1 part VAEs as stage 2 reads and writes motion.

    ``encode_fn`` / ``decode_fn`` are pure (params and normalisation are arguments, for ``jax.jit``):
    part vectors ``{part: [B, T, P]}`` <-> tokens [B, T / stride, C], tokens being the encoders' latent
    means ``(mean - latent_shift) * latent_scale`` with the parts' channels side by side (C = parts x Z).
    """

    cfg: MTAVAEConfig
    params: Any  # the part VAEs' params (a pytree)
    latent_shift: np.ndarray  # [C]
    latent_scale: np.ndarray  # [C]

    @functools.cached_property
    def module(self) -> MTAVAE:
        """The part VAEs' Linen module."""
        return MTAVAE(self.cfg)

    @property
    def parts(self) -> tuple[str, ...]:
        """The parts' names, in the order a token holds their channels."""
        return tuple(self.cfg.parts)

    @property
    def specs(self) -> tuple[PartSpec, ...]:
        """The parts' ``PartSpec`` (joints, translation, contact), in ``parts`` order."""
        return self.cfg.specs

    @property
    def stride(self) -> int:
        """Frames per token."""
        return self.cfg.vae.stride

    @property
    def code_dim(self) -> int:
        """Channels of one part in a token (Z)."""
        return self.cfg.vae.code_dim

    @property
    def token_dim(self) -> int:
        """C = parts x Z."""
        return len(self.cfg.parts) * self.cfg.vae.code_dim

    @property
    def context(self) -> int:
        """Tokens before a decoded frame that it depends on: one per kernel-3 convolution of a part decoder
        (``TCNDecoder``: the input projection, two residual blocks of two, one per layer, the output); two
        per convolution for a causal decoder. With parts of different depths, the deepest part's."""
        v = self.cfg.vae
        n = max(int(v.code_dim != w.width) + 4 + w.layers + 1 for w in map(self.cfg.vae_of, self.parts))
        return 2 * n if v.causal_decoder else n

    @property
    def lookahead(self) -> int:
        """Tokens after a decoded frame that it depends on: ``context`` for EMAGE's centred decoders, 0 for
        causal ones (``VAEConfig.causal_decoder``)."""
        return 0 if self.cfg.vae.causal_decoder else self.context

    @property
    def norm(self) -> dict:
        """The latent normalisation as ``encode_fn`` / ``decode_fn`` take it."""
        return {"latent_shift": self.latent_shift, "latent_scale": self.latent_scale}

    def to_tokens(self, latents, norm: dict | None = None):
        """Encoder means [..., C] -> tokens [..., C]: ``(latents - shift) * scale`` (``norm``: the
        normalisation as arrays, e.g. traced in a jitted function; default this codec's)."""
        n = self.norm if norm is None else norm
        return (latents - n["latent_shift"]) * n["latent_scale"]

    def from_tokens(self, tokens, norm: dict | None = None):
        """Tokens [..., C] -> decoder latents [..., C] (inverse of ``to_tokens``)."""
        n = self.norm if norm is None else norm
        return tokens / n["latent_scale"] + n["latent_shift"]

    def encode_fn(self, params, norm: dict, parts: dict, mask=None):
        """Part vectors ``{part: [B, T, P]}`` (``mask`` [B, T]: the real frames) -> tokens [B, T / stride, C]."""
        e = self.module.apply({"params": params}, parts, mask, method=MTAVAE.encode)
        return self.to_tokens(e.reshape(e.shape[0], e.shape[1], -1), norm)

    def decode_fn(self, params, norm: dict, tokens, mask=None) -> dict:
        """Tokens [B, T', C] (``mask`` [B, T']: the real tokens) -> part vectors ``{part: [B, T' * stride, P]}``."""
        z = self.from_tokens(tokens, norm)
        return self.module.apply({"params": params}, z.reshape(z.shape[0], z.shape[1], len(self.cfg.parts), -1), mask,
                                 method=MTAVAE.decode)


@functools.lru_cache(maxsize=16)
def codec_programs(cfg: MTAVAEConfig) -> tuple:
    """``(encode, decode)``: ``MotionCodec.encode_fn`` / ``decode_fn`` jitted, shared in this process by every codec
    of config ``cfg`` (their params and normalisation are arguments): a stage 1 loaded again traces nothing again."""
    codec = MotionCodec(cfg, None, None, None)
    return jax.jit(codec.encode_fn), jax.jit(codec.decode_fn)


@dataclasses.dataclass(frozen=True, eq=False)
class FeatureSpec:
    """The per-frame speech features a model was trained on: ``mfcc_dim`` MFCCs and onset/amplitude (the
    fusion block sees them standardised: ``(x - feature_shift) * feature_scale``, [Fl] each); ``hubert``:
    the HuBERT extractor's provenance (model path, weights' sha256, layer, chunking) or None; ``vocab``:
    the word vocabulary of the text branch, or None without one."""

    mfcc_dim: int
    feature_shift: np.ndarray  # [Fl]
    feature_scale: np.ndarray  # [Fl]
    hubert: dict | None = None
    vocab: Vocabulary | None = None

    @classmethod
    def from_manifest(cls, manifest: dict, vocab: Vocabulary | None, feature_shift, feature_scale) -> FeatureSpec:
        """The spec of a feature cache's manifest (``FeatureCache.manifest``)."""
        feats = manifest["features"]
        low = int(feats["mfcc"]["shape"][0]) + int(feats["onset_amp"]["shape"][0])
        hubert = feats["hubert"]["provenance"] if "hubert" in feats else None
        return cls(int(feats["mfcc"]["shape"][0]), per_dim(feature_shift, low, "feature_shift"),
                   per_dim(feature_scale, low, "feature_scale"), hubert, vocab)

    @property
    def norm(self) -> dict:
        """The feature normalisation as ``GestureModel.audio_text`` takes it."""
        return {"feature_shift": self.feature_shift, "feature_scale": self.feature_scale}


def fusion_inputs(batch: dict, norm: dict):
    """The fusion block's inputs from a batch or a window's features: ``low`` [B, T, Fl] (MFCC and onset /
    amplitude, ``(x - norm["feature_shift"]) * norm["feature_scale"]``), HuBERT [B, T, Fh] or None, word ids
    [B, T] or None: what training and generation both feed MMAG."""
    low = jnp.concatenate([jnp.asarray(batch["mfcc"]), jnp.asarray(batch["onset_amp"])], axis=-1)
    return (low - norm["feature_shift"]) * norm["feature_scale"], batch.get("hubert"), batch.get("word_ids")


@dataclasses.dataclass(frozen=True, eq=False)
class GestureModel:
    """A trained MAG model (see the module docstring for its fields); ``audio_text`` gives the fusion block's
    inputs."""

    cfg: MMAGConfig
    params: Any
    codec: MotionCodec
    features: FeatureSpec
    speakers: SpeakerSet
    seed_frames: int
    diffusion_steps: int
    schedule: str
    workdir: str | None = None
    module: MMAG | None = None  # the Linen module of ``cfg`` (default ``MMAG(cfg)``)

    def __post_init__(self):
        if self.module is None:
            object.__setattr__(self, "module", MMAG(self.cfg))

    @property
    def length(self) -> int:
        """L, tokens per window."""
        return self.cfg.length

    def audio_text(self, batch: dict, norm: dict | None = None):
        """``fusion_inputs`` of a window's features, standardised by this model's ``features.norm`` (or ``norm``)."""
        return fusion_inputs(batch, self.features.norm if norm is None else norm)
