"""optax optimiser from a config: AdamW with warmup then cosine or constant, global-norm clipping."""

from __future__ import annotations

import optax

from magjax.train.configs import OptimConfig


def learning_rate(cfg: OptimConfig) -> optax.Schedule:
    """The schedule: linear warmup from 0 over ``warmup_steps``, then cosine decay to ``final_lr_ratio`` x lr by
    ``total_steps`` (or constant)."""
    if cfg.schedule == "constant":
        decay = optax.constant_schedule(cfg.lr)
    else:
        decay = optax.cosine_decay_schedule(cfg.lr, max(cfg.total_steps - cfg.warmup_steps, 1), alpha=cfg.final_lr_ratio)
    if cfg.warmup_steps <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, cfg.lr, cfg.warmup_steps), decay], [cfg.warmup_steps])


def make_optimizer(cfg: OptimConfig) -> optax.GradientTransformation:
    """AdamW (``cfg.b1``, ``cfg.b2``, decoupled ``weight_decay`` on every leaf) at ``learning_rate(cfg)``, after
    clipping the gradients' global norm to ``cfg.grad_clip`` (0: no clipping)."""
    parts = [optax.clip_by_global_norm(cfg.grad_clip)] if cfg.grad_clip > 0 else []
    parts.append(optax.adamw(learning_rate(cfg), b1=cfg.b1, b2=cfg.b2, weight_decay=cfg.weight_decay))
    return optax.chain(*parts)
