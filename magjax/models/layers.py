"""Transformer pieces shared by the fusion block and MMAG: pre-LN blocks with an optional attention mask.

Dimension legend: B batch, S sequence, D width, H heads, Dh = D / H.

Parameter names follow timm's ViT ``Block`` (what MAR uses): ``norm1``, ``attn.qkv``, ``attn.proj``,
``norm2``, ``mlp.fc1``, ``mlp.fc2``; cross-attention blocks have ``norm_kv``, ``attn.q`` and ``attn.kv``.

``dtype`` is the compute dtype (params stay float32): bfloat16 runs the products in bf16, while layer
norms compute their statistics and attention its softmax in float32.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

_xavier = nn.initializers.xavier_uniform()
_zeros = nn.initializers.zeros


def _dense(features, name, dtype=jnp.float32):
    return nn.Dense(features, kernel_init=_xavier, bias_init=_zeros, name=name, dtype=dtype)


def layer_norm(name=None, dtype=jnp.float32, **kw):
    """LayerNorm, eps 1e-6; its statistics in float32 whatever ``dtype`` (Flax promotes them)."""
    return nn.LayerNorm(epsilon=1e-6, name=name, dtype=dtype, **kw)


class Attention(nn.Module):
    """Multi-head attention; self-attention (fused ``qkv``) or, given ``kv``, cross-attention (``q``, ``kv``).

    ``mask`` [B, 1 | H, S, S'] bool, True = may attend.
    """

    width: int
    heads: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, mask=None, kv=None):
        """``x`` [B, S, W] -> [B, S, W]; ``mask`` [B or 1, 1, S, S_kv] bool (True: may attend); ``kv`` [B, S_kv, W] for
        cross-attention."""
        b, s, d = x.shape
        h, dh = self.heads, self.width // self.heads
        if kv is None:
            q, k, v = jnp.split(_dense(3 * self.width, "qkv", self.dtype)(x), 3, axis=-1)
        else:
            q = _dense(self.width, "q", self.dtype)(x)
            k, v = jnp.split(_dense(2 * self.width, "kv", self.dtype)(kv), 2, axis=-1)
        split = lambda t: t.reshape(b, t.shape[1], h, dh).transpose(0, 2, 1, 3)
        q, k, v = split(q), split(k), split(v)
        logits = (jnp.einsum("bhqd,bhkd->bhqk", q, k) / jnp.sqrt(dh).astype(q.dtype)).astype(jnp.float32)
        if mask is not None:
            logits = jnp.where(mask, logits, jnp.finfo(logits.dtype).min)
        out = jnp.einsum("bhqk,bhkd->bhqd", jax.nn.softmax(logits, axis=-1).astype(v.dtype), v)
        return _dense(self.width, "proj", self.dtype)(out.transpose(0, 2, 1, 3).reshape(b, s, d))


class Mlp(nn.Module):
    """timm's MLP (``fc1``, exact GELU, ``fc2``)."""

    width: int
    hidden: int
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        """[..., width] -> [..., width]."""
        return _dense(self.width, "fc2", self.dtype)(nn.gelu(_dense(self.hidden, "fc1", self.dtype)(x), approximate=False))


class Block(nn.Module):
    """x + Attn(LN(x)[, LN(kv)]), then x + MLP(LN(x)); LN eps 1e-6, GELU (exact), no dropout.

    ``__call__(x [B, S, D], mask [B, 1 | H, S, S'] | None, kv [B, S', D] | None)``.
    """

    width: int
    heads: int
    mlp_ratio: float = 4.0
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, x, mask=None, kv=None):
        """``x`` [B, S, W] -> [B, S, W]; ``mask`` as ``Attention``'s; ``kv`` [B, S_kv, W] normalised by ``norm_kv``."""
        dt = self.dtype
        h = layer_norm("norm1", dt)(x)
        src = None if kv is None else layer_norm("norm_kv", dt)(kv)
        x = x + Attention(self.width, self.heads, dt, name="attn")(h, mask, src)
        return x + Mlp(self.width, int(self.width * self.mlp_ratio), dt, name="mlp")(layer_norm("norm2", dt)(x))


def band_mask(length: int, window: int):
    """[1, 1, L, L] bool: position i may attend to j when |i - j| <= window (local attention)."""
    i = jnp.arange(length)
    return (jnp.abs(i[:, None] - i[None, :]) <= window)[None, None]


def key_mask(valid):
    """[B, S] bool of valid keys -> [B, 1, S, S] attention mask (every query sees the valid keys)."""
    return jnp.broadcast_to(valid[:, None, None, :], (valid.shape[0], 1, valid.shape[1], valid.shape[1]))


def window_mask(buffer: int, length: int, window: int):
    """[1, 1, Nb + L, Nb + L] bool for MMAG's optional local attention: token i may attend to token j when
    |i - j| <= window; the Nb buffer tokens attend to and are seen by everything."""
    return window_mask_at(jnp.arange(buffer + length)[None], buffer, window)


def window_mask_at(positions, buffer: int, window: int):
    """``window_mask`` between the tokens at ``positions`` [B, S] (indices into buffer + window) -> [B, 1, S, S]."""
    i = positions[:, :, None]
    j = positions[:, None, :]
    return ((jnp.abs(i - j) <= window) | (i < buffer) | (j < buffer))[:, None]


def sincos_positions(n: int, width: int, offset: int = 0) -> np.ndarray:
    """[1, n, width] sine-cosine position table (sin half, then cos half; periods up to 10000), positions
    ``offset .. offset + n - 1``."""
    half = width // 2
    freq = 1.0 / 10000 ** (np.arange(half, dtype=np.float64) / max(half, 1))
    ang = (np.arange(n, dtype=np.float64) + offset)[:, None] * freq[None]
    table = np.concatenate([np.sin(ang), np.cos(ang)], axis=1)
    if table.shape[1] < width:
        table = np.pad(table, ((0, 0), (0, width - table.shape[1])))
    return table[None].astype(np.float32)
