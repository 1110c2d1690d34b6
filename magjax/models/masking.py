"""Random orders and masks for masked autoregressive training and sampling, with static shapes.

Dimension legend: B batch, L tokens per window. ``True`` in a mask = the token is hidden (to predict).
The first ``n_seed`` positions are seed frames: always visible, never in an order's prefix.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np


def random_orders(key, batch: int, length: int, n_seed: int = 0, known=None):
    """[B, L] int32: per row a random permutation of the free positions, then the given ones (the first
    ``n_seed``, or where ``known`` [B, L] or [L] bool is True), in position order.

    ``rank[b, i]`` (see ``ranks``) is the position of token i in row b's order. ``known`` equal to the first
    ``n_seed`` positions gives the same orders as ``n_seed`` alone.
    """
    noise = jax.random.uniform(key, (batch, length))
    given = jnp.arange(length)[None] < n_seed if known is None else jnp.asarray(known, bool)
    noise = jnp.where(given, 2.0, noise)  # given tokens sort last
    return jnp.argsort(noise, axis=1).astype(jnp.int32)


def ranks(orders):
    """Inverse permutation: [B, L] rank of each position in its row's order."""
    b, l = orders.shape
    return jnp.zeros((b, l), jnp.int32).at[jnp.arange(b)[:, None], orders].set(jnp.arange(l, dtype=jnp.int32)[None])


def mask_from_orders(orders, num_masked):
    """Hide the first ``num_masked`` (scalar or [B]) positions of each order: [B, L] bool."""
    num_masked = jnp.asarray(num_masked)
    if num_masked.ndim == 1:
        num_masked = num_masked[:, None]
    return ranks(orders) < num_masked


def truncated_normal_rate(key, low: float = 0.7, high: float = 1.0, mean: float = 1.0, std: float = 0.25):
    """MAR's training mask rate: N(mean, std) truncated to [low, high] (one draw per batch)."""
    a, b = (low - mean) / std, (high - mean) / std
    return mean + std * jax.random.truncated_normal(key, a, b)


def cosine_rate(key, batch: int):
    """MaskGIT's training rate: cos(pi / 2 * u), u ~ U(0, 1), one per row: [B]."""
    return jnp.cos(math.pi / 2 * jax.random.uniform(key, (batch,)))


def training_mask(key, batch: int, length: int, n_seed: int = 0, schedule: str = "truncnorm", min_rate: float = 0.7):
    """[B, L] bool training mask over the free positions: ceil(rate * free) hidden, at least 1."""
    k_order, k_rate = jax.random.split(key)
    free = length - n_seed
    orders = random_orders(k_order, batch, length, n_seed)
    if schedule == "truncnorm":
        rate = jnp.broadcast_to(truncated_normal_rate(k_rate, low=min_rate), (batch,))
    elif schedule == "cosine":
        rate = cosine_rate(k_rate, batch)
    else:
        raise ValueError(f"unknown mask schedule {schedule!r} (truncnorm, cosine)")
    n = jnp.clip(jnp.ceil(rate * free), 1, free).astype(jnp.int32)
    return mask_from_orders(orders, n)


def span_mask(key, batch: int, length: int, n_seed: int = 0, end_share: float = 0.5):
    """[B, L] bool: per row one contiguous hidden span of the free positions, its length uniform in
    1 .. free; with probability ``end_share`` it ends at the window's end (what a live stream's next hop
    hides: everything before it known), else it starts anywhere it fits (in-filling between known tokens)."""
    k_len, k_start, k_end = jax.random.split(key, 3)
    free = length - n_seed
    m = jax.random.randint(k_len, (batch,), 1, free + 1)
    start = n_seed + jnp.floor(jax.random.uniform(k_start, (batch,)) * (free - m + 1)).astype(jnp.int32)
    start = jnp.where(jax.random.uniform(k_end, (batch,)) < end_share, length - m, start)
    pos = jnp.arange(length)[None]
    return (pos >= start[:, None]) & (pos < (start + m)[:, None])


def hidden_counts(num_iter: int, free: int) -> np.ndarray:
    """[num_iter + 1] int32: tokens hidden before each round (``free`` first) and after each round (the
    last: 0), computed on the host (float64, as MAR) so that shapes can depend on them."""
    steps = np.arange(num_iter)
    n = np.clip(np.floor(free * np.cos(math.pi / 2.0 * (steps + 1) / num_iter)).astype(np.int64), 1, free)
    n = np.where(steps + 1 >= num_iter, 0, n)
    return np.concatenate([[free], n]).astype(np.int32)


def hidden_counts_table(num_iter: int, length: int) -> np.ndarray:
    """[length + 1, num_iter + 1] int32: ``hidden_counts(num_iter, f)`` for every free count f = 0 .. length
    (f = 0: nothing to reveal), so a traced per-row free count can index its schedule."""
    return np.stack([hidden_counts(num_iter, f) if f else np.zeros(num_iter + 1, np.int32) for f in range(length + 1)])


def unmask_schedule(step, num_iter: int, free: int):
    """How many tokens stay hidden after iteration ``step`` (0-based, may be traced) of ``num_iter`` (MAR /
    MaskGIT cosine): floor(free * cos(pi/2 * (step + 1) / num_iter)) in float64 as MAR computes it (float32
    rounds 10 * cos(pi / 3) down to 4), at least 1 while iterations remain, 0 after the last."""
    return jnp.asarray(hidden_counts(num_iter, free))[step + 1]
