"""Transformer pieces shared by the fusion block and MMAG: pre-LN blocks with an optional attention mask.

Dimension legend: B batch, S sequence, D width, H heads.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

_xavier = nn.initializers.xavier_uniform()


class Block(nn.Module):
    """timm-ViT-style block: x + Attn(LN(x)), then x + MLP(LN(x)); LN eps 1e-6, qkv bias, GELU, no dropout.

    ``__call__(x [B, S, D], mask [B, 1 | H, S, S] bool | None, kv [B, S', D] | None)``: ``mask`` True = may attend;
    ``kv`` gives cross-attention keys/values (local attention between two streams).
    """

    width: int
    heads: int
    mlp_ratio: float = 4.0

    @nn.compact
    def __call__(self, x, mask=None, kv=None):
        h = nn.LayerNorm(epsilon=1e-6, name="norm1")(x)
        src = h if kv is None else nn.LayerNorm(epsilon=1e-6, name="norm_kv")(kv)
        x = x + nn.MultiHeadDotProductAttention(num_heads=self.heads, kernel_init=_xavier, name="attn")(h, src, mask=mask)
        h = nn.LayerNorm(epsilon=1e-6, name="norm2")(x)
        h = nn.Dense(int(self.width * self.mlp_ratio), kernel_init=_xavier, name="fc1")(h)
        return x + nn.Dense(self.width, kernel_init=_xavier, name="fc2")(nn.gelu(h, approximate=False))


def band_mask(length: int, window: int):
    """[1, 1, L, L] bool: position i may attend to j when |i - j| <= window (local attention)."""
    i = jnp.arange(length)
    return (jnp.abs(i[:, None] - i[None, :]) <= window)[None, None]


def key_mask(valid):
    """[B, S] bool of valid keys -> [B, 1, S, S] attention mask (every query sees the valid keys)."""
    return jnp.broadcast_to(valid[:, None, None, :], (valid.shape[0], 1, valid.shape[1], valid.shape[1]))
