"""optax optimiser from a config: AdamW with warmup then cosine or constant, global-norm clipping."""

from __future__ import annotations

import dataclasses

import optax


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


def learning_rate(cfg: OptimConfig) -> optax.Schedule:
    if cfg.schedule == "constant":
        decay = optax.constant_schedule(cfg.lr)
    else:
        decay = optax.cosine_decay_schedule(cfg.lr, max(cfg.total_steps - cfg.warmup_steps, 1), alpha=cfg.final_lr_ratio)
    if cfg.warmup_steps <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, cfg.lr, cfg.warmup_steps), decay], [cfg.warmup_steps])


def make_optimizer(cfg: OptimConfig) -> optax.GradientTransformation:
    parts = [optax.clip_by_global_norm(cfg.grad_clip)] if cfg.grad_clip > 0 else []
    parts.append(optax.adamw(learning_rate(cfg), b1=cfg.b1, b2=cfg.b2, weight_decay=cfg.weight_decay))
    return optax.chain(*parts)
