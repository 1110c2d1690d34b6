"""MAR's per-token diffusion head (``SimpleMLPAdaLN`` of LTH14/mar ``models/diffloss.py``) in Flax.

Dimension legend: N token rows (B * L, repeated ``diffusion_batch_mul`` times), C token channels
(MMAG: 3 parts x 64 latents = 192, or per part 64), Zc condition width (the transformer's output), W width.

Structure (MAR's): t -> 256-d sinusoidal features (cos half, then sin half) -> Linear -> SiLU -> Linear;
c -> Linear; y = t_emb + c_emb. x -> Linear(C, W), then ``depth`` residual blocks
``x + gate * MLP(modulate(LN(x), shift, scale))`` with (shift, scale, gate) = Linear(SiLU(y)), then DiT's
final layer (LN without affine, adaLN shift/scale, Linear to C or 2C with learned variance). The adaLN
projections and the output layer start at zero, so the head outputs 0 at initialisation.

Parameter names follow MAR's state_dict (``net.`` prefix stripped): ``time_embed.mlp.0``,
``cond_embed``, ``input_proj``, ``res_blocks.{i}.in_ln``, ``res_blocks.{i}.mlp.{0,2}``,
``res_blocks.{i}.adaLN_modulation.1``, ``final_layer.linear``, ``final_layer.adaLN_modulation.1``.
"""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp

_xavier = nn.initializers.xavier_uniform()
_zeros = nn.initializers.zeros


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
    """

    token_dim: int = 192
    cond_dim: int = 768
    width: int = 1024
    depth: int = 3
    learn_sigma: bool = True
    freq_dim: int = 256

    @property
    def out_dim(self) -> int:
        return 2 * self.token_dim if self.learn_sigma else self.token_dim


def timestep_features(t, dim: int, max_period: float = 10000.0):
    """[N] integer (or float) timesteps -> [N, dim] features: cos(t f_k) then sin(t f_k), f_k = P^(-k/half)."""
    half = dim // 2
    freqs = jnp.exp(-math.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    args = jnp.asarray(t, jnp.float32)[:, None] * freqs[None]
    emb = jnp.concatenate([jnp.cos(args), jnp.sin(args)], axis=-1)
    if dim % 2:
        emb = jnp.concatenate([emb, jnp.zeros_like(emb[:, :1])], axis=-1)
    return emb


def _modulate(x, shift, scale):
    return x * (1 + scale) + shift


class TimestepEmbedder(nn.Module):
    width: int
    freq_dim: int = 256

    @nn.compact
    def __call__(self, t):
        normal = nn.initializers.normal(0.02)
        h = nn.Dense(self.width, kernel_init=normal, bias_init=_zeros, name="mlp_0")(timestep_features(t, self.freq_dim))
        return nn.Dense(self.width, kernel_init=normal, bias_init=_zeros, name="mlp_2")(nn.silu(h))


class ResBlock(nn.Module):
    width: int

    @nn.compact
    def __call__(self, x, y):
        mod = nn.Dense(3 * self.width, kernel_init=_zeros, bias_init=_zeros, name="adaLN_modulation_1")(nn.silu(y))
        shift, scale, gate = jnp.split(mod, 3, axis=-1)
        h = _modulate(nn.LayerNorm(epsilon=1e-6, name="in_ln")(x), shift, scale)
        h = nn.Dense(self.width, kernel_init=_xavier, bias_init=_zeros, name="mlp_0")(h)
        h = nn.Dense(self.width, kernel_init=_xavier, bias_init=_zeros, name="mlp_2")(nn.silu(h))
        return x + gate * h


class FinalLayer(nn.Module):
    width: int
    out_dim: int

    @nn.compact
    def __call__(self, x, y):
        mod = nn.Dense(2 * self.width, kernel_init=_zeros, bias_init=_zeros, name="adaLN_modulation_1")(nn.silu(y))
        shift, scale = jnp.split(mod, 2, axis=-1)
        x = _modulate(nn.LayerNorm(epsilon=1e-6, use_scale=False, use_bias=False, name="norm_final")(x), shift, scale)
        return nn.Dense(self.out_dim, kernel_init=_zeros, bias_init=_zeros, name="linear")(x)


class SimpleMLPAdaLN(nn.Module):
    """``(x [N, C], t [N] int, c [N, Zc]) -> [N, C or 2C]`` (eps, and the variance channels when learnt)."""

    cfg: DiffLossConfig

    @nn.compact
    def __call__(self, x, t, c):
        cfg = self.cfg
        y = TimestepEmbedder(cfg.width, cfg.freq_dim, name="time_embed")(t)
        y = y + nn.Dense(cfg.width, kernel_init=_xavier, bias_init=_zeros, name="cond_embed")(c)
        h = nn.Dense(cfg.width, kernel_init=_xavier, bias_init=_zeros, name="input_proj")(x)
        for i in range(cfg.depth):
            h = ResBlock(cfg.width, name=f"res_blocks_{i}")(h, y)
        return FinalLayer(cfg.width, cfg.out_dim, name="final_layer")(h, y)


def cfg_forward(apply_fn, x, t, c, cfg_scale, token_dim: int):
    """MAR's ``forward_with_cfg``: rows are [cond; uncond] halves sharing the first half's x; the eps
    channels are guided, uncond + s (cond - uncond), and copied to both halves; variance passes through."""
    half = x[: x.shape[0] // 2]
    out = apply_fn(jnp.concatenate([half, half], 0), t, c)
    eps, rest = out[:, :token_dim], out[:, token_dim:]
    cond, uncond = jnp.split(eps, 2, axis=0)
    guided = uncond + cfg_scale * (cond - uncond)
    return jnp.concatenate([jnp.concatenate([guided, guided], 0), rest], axis=1)


