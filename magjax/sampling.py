"""MMAG sampling: iterative unmasking with the cosine schedule and a DDPM chain per round, in one jitted
function per window shape (``lax.fori_loop`` over rounds, ``lax.scan`` over diffusion steps).

Dimension legend: B batch, L tokens per window, C token channels, T audio-aligned frames.

Every round predicts all hidden tokens (static shapes) and keeps those the schedule reveals; seed
tokens (the first ``n_seed``) are given and never resampled. With guidance (``cfg > 1``) the batch is
doubled into [conditioned; dropped-condition] halves sharing the same noisy inputs (MAR's
``forward_with_cfg``); the scale follows MAR's "linear" schedule (1 + (cfg - 1) * revealed / L) or
stays constant.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from magjax.diffusion import Diffusion
from magjax.masking import random_orders, ranks, unmask_schedule
from magjax.models.diffloss import cfg_forward
from magjax.models.mar import MMAG


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Attributes:
      num_iter: unmasking rounds per window.
      diffusion_steps: respacing of the 1000-step diffusion for sampling (MAR: "100").
      cfg: guidance scale (1 = none); cfg_schedule: "linear" (MAR) or "constant".
      temperature: scales the DDPM step noise (MAR's tau).
      method: "ddpm" (ancestral, MAR) or "ddim" (IDDPM's ``ddim_sample``, ``eta`` 0 = deterministic);
        with "ddim" the respacing ``diffusion_steps`` is the DDIM stride ("ddim50" or "50").
      clip_x0: clamp the predicted x0 to [-clip_x0, clip_x0] at every step (0 = off, MAR's
        ``clip_denoised=False``). Tokens are latents divided by their training std, so 5 only cuts what is
        far outside the data; without it an undertrained model's first step (abar ~ 2e-9) explodes.
    """

    num_iter: int = 16
    diffusion_steps: str = "50"
    cfg: float = 1.0
    cfg_schedule: str = "linear"
    temperature: float = 1.0
    method: str = "ddpm"
    eta: float = 0.0
    clip_x0: float = 5.0

    def __post_init__(self):
        if self.method not in ("ddpm", "ddim"):
            raise ValueError(f"unknown sampling method {self.method!r}: use ddpm or ddim")
        if self.cfg_schedule not in ("linear", "constant"):
            raise ValueError(f"unknown cfg schedule {self.cfg_schedule!r}: use linear or constant")
        if self.num_iter < 1:
            raise ValueError(f"num_iter must be >= 1, got {self.num_iter}")


def make_window_sampler(task, scfg: SamplerConfig, n_seed: int):
    """``sample(params, low [B,L,Fl], hubert, word_ids, speaker [B], seed_tokens [B,L,C], key) -> [B, L, C]``
    (jitted; compiled once per batch/window shape)."""
    model: MMAG = task.model
    base = task.tcfg
    diffusion = Diffusion.create(base.diffusion_steps, base.schedule, respacing=scfg.diffusion_steps,
                                 learn_sigma=task.cfg.diffloss.learn_sigma)
    c = task.cfg.token_dim
    guided = scfg.cfg != 1.0

    @jax.jit
    def sample(params, low, hubert, word_ids, speaker, seed_tokens, key):
        apply = functools.partial(model.apply, {"params": params})
        b, l, _ = seed_tokens.shape
        cond = apply(low, hubert, word_ids, method=MMAG.condition)
        k_order, k_loop = jax.random.split(key)
        rank = ranks(random_orders(k_order, b, l, n_seed))
        free = l - n_seed
        hidden0 = jnp.broadcast_to(jnp.arange(l)[None] >= n_seed, (b, l))
        tokens0 = jnp.where(hidden0[..., None], 0.0, seed_tokens)
        if guided:
            cond2, spk2 = jnp.concatenate([cond, cond]), jnp.concatenate([speaker, speaker])
            drop2 = jnp.concatenate([jnp.zeros((b,), bool), jnp.ones((b,), bool)])

        def round_(s, carry):
            tokens, hidden = carry
            ks = jax.random.fold_in(k_loop, s)
            if guided:
                z = apply(jnp.concatenate([tokens, tokens]), jnp.concatenate([hidden, hidden]), cond2, spk2, drop2)
            else:
                z = apply(tokens, hidden, cond, speaker, jnp.zeros((b,), bool))
            n_next = unmask_schedule(s, scfg.num_iter, free)
            scale = 1.0 + (scfg.cfg - 1.0) * (l - n_next) / l if scfg.cfg_schedule == "linear" else scfg.cfg
            zr = z.reshape(z.shape[0] * l, -1)
            n = b * l

            def step(x, i):
                t = jnp.full((n,), i, jnp.int32)
                tm = diffusion.model_timesteps(t)
                if guided:
                    out = cfg_forward(lambda xx, tt, cc: apply(xx, tt, cc, method=MMAG.denoise),
                                      jnp.concatenate([x, x]), jnp.concatenate([tm, tm]), zr, scale, c)[:n]
                else:
                    out = apply(x, tm, zr, method=MMAG.denoise)
                noise = jax.random.normal(jax.random.fold_in(ks, i + 1), x.shape)
                if scfg.method == "ddim":
                    return diffusion.ddim_sample(out, x, t, noise, scfg.eta, scfg.clip_x0), None
                return diffusion.p_sample(out, x, t, noise, scfg.temperature, scfg.clip_x0), None

            x_T = jax.random.normal(jax.random.fold_in(ks, 0), (n, c))
            x, _ = jax.lax.scan(step, x_T, jnp.arange(diffusion.num_steps - 1, -1, -1))
            new_hidden = hidden & (rank < n_next)
            reveal = hidden & ~new_hidden
            tokens = jnp.where(reveal[..., None], x.reshape(b, l, c), tokens)
            return tokens, new_hidden

        tokens, _ = jax.lax.fori_loop(0, scfg.num_iter, round_, (tokens0, hidden0))
        return tokens

    return sample
