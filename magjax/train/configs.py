"""The training configs: frozen dataclasses a config file builds and the training machinery takes (no
jax needed to import them)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Attributes:
      batch_size: global batch (windows per step over all devices and processes).
      steps: optimiser steps of the run.
      seed: base key and data order.
      log_every, eval_every, ckpt_every: intervals in steps (0 = never for eval).
      eval_batches: validation batches per evaluation.
      keep: checkpoints kept.
      grad_accum: micro-batches per update (K): each step runs ``batch_size / K`` windows at a time and
        makes one update that equals the update from the whole batch (``make_step``); ``batch_size`` must
        divide by K x the devices.
      state_sharding: "replicated" (every device holds params, EMA and optimiser state) or "fsdp" (each is
        split over the devices where a dimension divides; what lets a state that does not fit one device
        per replica train: BENCHMARKS.md, "Data parallel and sharded state").
      prefetch: batches transferred to the devices ahead of the step (0 = each when its step starts).
      compute_dtype: "float32" or "bfloat16" (mixed precision for GPU/TPU: the trained model's products in
        bf16; params, optimiser state, layer-norm statistics, softmax, the diffusion schedule and the losses
        in float32). On CPU bf16 is slower than float32 (BENCHMARKS.md); use it on accelerators.
    """

    batch_size: int = 64
    steps: int = 10_000
    seed: int = 0
    log_every: int = 50
    eval_every: int = 1000
    ckpt_every: int = 1000
    eval_batches: int = 8
    keep: int = 3
    grad_accum: int = 1
    state_sharding: str = "replicated"
    prefetch: int = 2
    compute_dtype: str = "float32"

    def __post_init__(self):
        if self.grad_accum < 1:
            raise ValueError(f"grad_accum must be >= 1, got {self.grad_accum}")
        if self.state_sharding not in ("replicated", "fsdp"):
            raise ValueError(f"state_sharding must be 'replicated' or 'fsdp', got {self.state_sharding!r}")
        if self.compute_dtype not in ("float32", "bfloat16"):
            raise ValueError(f"compute_dtype must be 'float32' or 'bfloat16', got {self.compute_dtype!r}")
        if self.prefetch < 0:
            raise ValueError(f"prefetch must be >= 0, got {self.prefetch}")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Attributes:
      lr: peak learning rate (EMAGE's VQ-VAEs: 3e-4).
      b1, b2: Adam betas (EMAGE: 0.5, 0.999).
      weight_decay: decoupled (AdamW) weight decay.
      warmup_steps: linear warmup from 0.
      schedule: "cosine" (to ``final_lr_ratio * lr`` at ``total_steps``) or "constant".
      total_steps: the schedule's length (the run's steps).
      grad_clip: global-norm clipping (0 = off).
      ema_decay: EMA of the params (0 = EMA equals the params).
    """

    lr: float = 3e-4
    b1: float = 0.5
    b2: float = 0.999
    weight_decay: float = 0.0
    warmup_steps: int = 0
    schedule: str = "cosine"
    total_steps: int = 100_000
    final_lr_ratio: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.999

    def __post_init__(self):
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"schedule must be 'cosine' or 'constant', got {self.schedule!r}")


@dataclasses.dataclass(frozen=True)
class MMAGTrainConfig:
    """Attributes:
      diffusion_steps, schedule: the training diffusion (MAR: 1000, cosine).
      diffusion_mul: repeats of each token row with independent t and noise (MAR: 4).
      cond_drop: probability of dropping speaker and audio-text conditioning (CFG; MAR: 0.1).
      text_drop: probability that a training window's words are replaced by "no transcript" (every frame
        PAD, what generation without ``--textgrid`` / ``--transcript`` feeds), independently of
        ``cond_drop``; 0 (the default, and the paper) trains with words always present, so audio-only
        generation is an input the model never saw (docs/stage2_conditioning.md, section 7).
      seed_frames: leading frames that stay visible (the long-form protocol's 4).
      part_hint_prob: with a ``part_hints`` model, the share of training windows whose hidden tokens get a
        random proper subset of the parts given (EMAGE's masked gesture reconstruction, per part).
      span_prob: the share of training windows whose hidden tokens are one contiguous span instead of MAR's
        random ~70-100% (``masking.span_mask``: half of the spans end at the window's end). A stream with a short
        hop (``magjax stream --hop``) and in-filling hints give the model windows mostly known with one hidden
        stretch, which MAR's masks never show it; 0 (the default, and the paper) trains MAR's masks only.
      mask_schedule: "truncnorm" (MAR, rates in [mask_min, 1]) or "cosine" (MaskGIT).
      latent_norm: "dim" (default): every latent dimension standardised (its training mean and std);
        "scalar": MAR's one constant 1 / std over all dimensions. MAR's single VAE has near-isotropic
        latents; magjax's three part VAEs do not (tiny: the lower part's latent std is 1/5 of the upper's),
        and with one constant the head's uniform errors swamp the small part, whose decoder (root
        orientation and translation) turns them into whole-body jitter (docs/stage2_conditioning.md, section 2).
      feature_norm: "dim" (default): the low-level audio features (MFCC, onset/amplitude) standardised per
        dimension (training mean / std) before the fusion block; "none": raw, as checkpoints from before the
        option load. Raw MFCC c0 is about -545 +- 98 next to onset strengths of 0.06 +- 0.24, so the fusion's
        first Dense saw the onsets 1000x smaller than loudness (docs/stage2_conditioning.md, section 3).
    """

    diffusion_steps: int = 1000
    schedule: str = "cosine"
    diffusion_mul: int = 4
    cond_drop: float = 0.1
    text_drop: float = 0.0
    seed_frames: int = 4
    part_hint_prob: float = 0.5
    span_prob: float = 0.0
    mask_schedule: str = "truncnorm"
    mask_min: float = 0.7
    latent_norm: str = "dim"
    feature_norm: str = "dim"


@dataclasses.dataclass(frozen=True)
class FGDLoss:
    """The FGD evaluator autoencoder's loss weights: reconstruction L1 (``rec``) and velocity L1 (``vel``)."""

    rec: float = 1.0
    vel: float = 1.0
