"""The models' configs: frozen dataclasses a config file builds and a model takes (no jax needed to
import them). Shapes and the paper's values are in each docstring."""

from __future__ import annotations

import dataclasses

from magjax.core.parts import SPLITS, PartSpec, as_spec, check_split


@dataclasses.dataclass(frozen=True)
class VAEConfig:
    """One part's autoencoder.

    Attributes:
      width: TCN channels (EMAGE ``vae_length``: 256).
      layers: TCN blocks in encoder and decoder (EMAGE ``vae_layer``; the paper: four).
      latent_dim: Z, latent channels per frame (paper: 64).
      variational: Gaussian latent with KL (VAE); False = deterministic autoencoder.
      quantize: EMAGE's VQ-VAE (codebook on the W-channel encoder output; latent_dim is ignored).
      codebook_size, beta: the quantiser's K and commitment weight (EMAGE: 256, 1.0).
      stride: temporal downsampling of the latent (1 = one latent per frame; 2 or 4 halve it once/twice).
      causal_decoder: the decoder's kernel-3 convolutions read the two tokens before a frame and none after
        (EMAGE's are centred: a frame reads ``layers + 5`` tokens either side), so a decoded frame waits for
        no later token: a live stream hands it out as soon as its own token exists (``magjax stream --hop``).
        The encoder stays centred (it only encodes given motion). BENCHMARKS.md ("Live gestures") measures
        what it costs in reconstruction.
    """

    width: int = 256
    layers: int = 4
    latent_dim: int = 64
    variational: bool = True
    quantize: bool = False
    codebook_size: int = 256
    beta: float = 1.0
    stride: int = 1
    causal_decoder: bool = False

    def __post_init__(self):
        if self.stride not in (1, 2, 4):
            raise ValueError(f"stride must be 1, 2 or 4, got {self.stride}")
        if {1: 0, 2: 1, 4: 2}[self.stride] > self.layers:
            raise ValueError(f"stride {self.stride} needs at least log2(stride) layers, got {self.layers}")

    @property
    def code_dim(self) -> int:
        """Channels of the latent the decoder takes."""
        return self.width if self.quantize else self.latent_dim

    @property
    def n_down(self) -> int:
        """Temporal halvings of the encoder (and doublings of the decoder): 0, 1 or 2 for stride 1, 2 or 4."""
        return {1: 0, 2: 1, 4: 2}[self.stride]


@dataclasses.dataclass(frozen=True)
class MTAVAEConfig:
    """The part VAEs and their alignment heads.

    Attributes:
      vae: the part VAEs' architecture (each part's unless ``part_vae`` gives its own).
      parts: the parts' names, in the order a token concatenates their latents (``magjax.core.parts``: the
        named parts and splits, EMAGE's upper, hands, lower by default).
      extra_parts: parts defined here (``PartSpec`` or its fields: name, joints, translation, contact) that
        ``parts`` may name beside the built-in ones.
      part_vae: one ``VAEConfig`` per part, in ``parts`` order (empty: ``vae`` for all). Width, layers and
        the variational choice may differ; the latent channels, stride and decoder causality must be the
        same (one token holds every part's latent of one time step).
      align_audio, align_text: contrastive alignment to the frozen audio / text embeddings (MA, MT, MTA).
      embed_dim: D, width of the frozen embedder's space (CLAP: 512; the paper's WavCaps: 1024).
      learn_temperature: CLIP-style learnable logit scale (else fixed 1/temperature).
      temperature: initial / fixed temperature of the InfoNCE logits on L2-normalised embeddings.
    """

    vae: VAEConfig = VAEConfig()
    parts: tuple[str, ...] = SPLITS["emage"]
    extra_parts: tuple[PartSpec, ...] = ()
    part_vae: tuple[VAEConfig, ...] = ()
    align_audio: bool = True
    align_text: bool = True
    embed_dim: int = 512
    learn_temperature: bool = False
    temperature: float = 0.07

    def __post_init__(self):
        object.__setattr__(self, "parts", tuple(self.parts))
        object.__setattr__(self, "extra_parts", tuple(as_spec(p) for p in self.extra_parts))
        object.__setattr__(self, "part_vae", tuple(v if isinstance(v, VAEConfig) else VAEConfig(**v) for v in self.part_vae))
        extra = {p.name: p for p in self.extra_parts}
        check_split(tuple(as_spec(n, extra) for n in self.parts))
        if self.part_vae and len(self.part_vae) != len(self.parts):
            raise ValueError(f"part_vae has {len(self.part_vae)} entries for the {len(self.parts)} parts {list(self.parts)}")
        for name, v in zip(self.parts, self.part_vae, strict=bool(self.part_vae)):  # no part_vae: none to check
            for field in ("code_dim", "stride", "causal_decoder"):
                if getattr(v, field) != getattr(self.vae, field):
                    raise ValueError(f"part {name!r}: its VAE's {field} {getattr(v, field)} differs from the others' "
                                     f"{getattr(self.vae, field)} (a token holds every part's latent)")

    @property
    def specs(self) -> tuple[PartSpec, ...]:
        """The parts' ``PartSpec``, in ``parts`` order."""
        extra = {p.name: p for p in self.extra_parts}
        return tuple(as_spec(n, extra) for n in self.parts)

    def vae_of(self, part: str) -> VAEConfig:
        """The VAE config of part ``part``."""
        return self.part_vae[self.parts.index(part)] if self.part_vae else self.vae

    @property
    def aligned(self) -> bool:
        """Whether the part VAEs carry contrastive heads (aligned to CLAP audio, text or both)."""
        return self.align_audio or self.align_text


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of the terms (lambda_KL and lambda_c are the paper's)."""

    rec: float = 1.0
    vel: float = 1.0
    acc: float = 1.0
    trans: float = 1.0
    trans_vel: float = 1.0
    contact: float = 1.0
    expressions: float = 1.0
    expressions_vel: float = 1.0
    expressions_acc: float = 1.0
    kl: float = 1e-4
    contrastive: float = 0.1
    vq: float = 1.0


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """The HGAT fusion block (``kind='hgat'``; ``'mlp'``: the w/o-HGAT ablation): ``low_dim`` MFCC + onset / amplitude
    channels, ``hubert_dim`` HuBERT channels (0: none), word embeddings of ``text_dim`` over ``vocab_size`` words when
    ``text``, a local cross-attention of ``local_window`` frames each side, ``layers`` merging self-attention blocks of
    ``heads`` heads at ``width``, sin-cos ``positions`` or none."""

    kind: str = "hgat"
    width: int = 256
    low_dim: int = 42
    hubert_dim: int = 0
    text: bool = True
    vocab_size: int = 0
    text_dim: int = 300
    local_window: int = 8
    heads: int = 4
    layers: int = 1
    positions: str = "sincos"

    def __post_init__(self):
        if self.kind not in ("hgat", "mlp"):
            raise ValueError(f"fusion kind must be 'hgat' or 'mlp', got {self.kind!r}")
        if self.positions not in ("sincos", "none"):
            raise ValueError(f"fusion positions must be 'sincos' or 'none', got {self.positions!r}")


PROCESSES = ("ddpm", "flow", "meanflow")


@dataclasses.dataclass(frozen=True)
class DiffLossConfig:
    """Attributes:
      token_dim: C, channels of one token.
      cond_dim: Zc, width of the per-token condition z.
      width: W (MAR constructor default 1024).
      depth: residual blocks (MAR: 3).
      learn_sigma: output 2C (eps and the learned-range variance interpolation), MAR's default; False =
        pure eps-MSE with fixed variance (MAG's eq. 5, MARDM).
      freq_dim: sinusoidal timestep features (256).
      process: what the head is trained to do and sampled with: "ddpm" (MAR's recipe: the noise of a cosine
        diffusion, eq. 5) or "flow" (flow matching, ``magjax.models.flow``: the velocity of the straight path
        between the token and noise, sampled in a few Euler or Heun steps) or "meanflow" (MeanFlow: the average
        velocity over an interval, the head fed its length too, sampled in 1-2 steps). The flows' output is a
        velocity alone, so ``learn_sigma`` must be False.
    """

    token_dim: int = 192
    cond_dim: int = 768
    width: int = 1024
    depth: int = 3
    learn_sigma: bool = True
    freq_dim: int = 256
    process: str = "ddpm"

    def __post_init__(self):
        if self.process not in PROCESSES:
            raise ValueError(f"diffloss.process {self.process!r}: use {' or '.join(PROCESSES)}")
        if self.process != "ddpm" and self.learn_sigma:
            raise ValueError(f"diffloss.process {self.process!r} predicts a velocity, no variance: set diffloss.learn_sigma=False")

    @property
    def out_dim(self) -> int:
        """The head's output channels: eps and the variance interpolation (2C) when ``learn_sigma``, else C."""
        return 2 * self.token_dim if self.learn_sigma else self.token_dim


@dataclasses.dataclass(frozen=True)
class MMAGConfig:
    """Attributes:
      token_dim: C (parts x latent channels).
      length: L, tokens per window (64 frames).
      width, enc_depth, dec_depth, heads: the transformer.
      buffer: Nb buffer tokens carrying the speaker.
      num_speakers: rows of the speaker embedding (BEAT2: 25).
      fusion: the audio-text block; diffloss: the per-token head (its cond_dim is set to ``width``).
      pos_init: initial value of the (learned) position embeddings: "normal" (MAR's N(0, 0.02)) or
        "sincos" (1-D sine-cosine over the buffer + L positions, MAE's fixed table used as an init). At
        the tiny size neither made attention local within 1500-5000 steps (BENCHMARKS.md, "Does stage 2
        listen"), so MAR's choice stays the default.
      attn_window: 0 = full attention (MAR); > 0 limits token-token attention in the encoder and decoder to
        |i - j| <= attn_window frames (buffer tokens stay global). A locality prior for small data, where
        the full-attention tiny model memorised training windows instead of reading its neighbours.
      part_hints: the transformer also takes partly given tokens (gesture hints that keep some parts): such a
        token enters the encoder with its given parts' channels (the others zeroed) plus a learned embedding
        of which parts are given (``part_embed``, [parts, D]), and training gives random parts of the hidden
        tokens of some windows (``MMAGTrainConfig.part_hint_prob``). False (the default): the model has no
        such input and a part hint is kept by writing its channels back along each diffusion chain alone
        (training-free, works with any checkpoint). The default is False because, measured on the demo's
        tiny model (BENCHMARKS.md "Gesture hints"), both keep a part at the VAE's floor and the trained
        variant's free parts followed the speech less (wrist-loudness r +0.43 against +0.47 with the hands
        kept, and +0.28 against +0.23 under shuffled speech).
      n_parts: P, the parts a token holds (stage 1's, C / P channels each; ``magjax train mmag`` sets it).
    """

    token_dim: int = 192
    length: int = 64
    width: int = 512
    enc_depth: int = 4
    dec_depth: int = 4
    heads: int = 8
    buffer: int = 8
    num_speakers: int = 25
    fusion: FusionConfig = FusionConfig()
    diffloss: DiffLossConfig = DiffLossConfig(token_dim=192, cond_dim=512, width=512, depth=3, learn_sigma=False)
    pos_init: str = "normal"
    attn_window: int = 0
    part_hints: bool = False
    n_parts: int = 3

    def __post_init__(self):
        if self.pos_init not in ("sincos", "normal"):
            raise ValueError(f"unknown pos_init {self.pos_init!r}: use sincos or normal")


@dataclasses.dataclass(frozen=True)
class FGDConfig:
    """Attributes (EMAGE's ``configs/emage.yaml`` values as defaults):
      in_dim: 330 (55 x rot6d); length: feature width 240 (``vae_length``); layers: 4 (``vae_layer``);
      grow: per-layer channel growth (``vae_grow``); channel_base: 6; skeleton_dist: 2;
      window: training window in frames (``vae_test_len``, 32).
    """

    in_dim: int = 330
    length: int = 240
    layers: int = 4
    grow: tuple = (1, 1, 2, 1)
    channel_base: int = 6
    skeleton_dist: int = 2
    window: int = 32

    def __post_init__(self):
        object.__setattr__(self, "grow", tuple(int(g) for g in self.grow))  # lists from JSON/ConfigDicts: hashable
        if len(self.grow) != self.layers:
            raise ValueError(f"FGDConfig.grow has {len(self.grow)} entries for {self.layers} layers")
