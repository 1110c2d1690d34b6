"""MAR's per-token diffusion head (``SimpleMLPAdaLN`` of LTH14/mar ``models/diffloss.py``) in Flax.

Dimension legend: N token rows (B * L, repeated ``diffusion_batch_mul`` times), C token channels
(MMAG: 3 parts x 64 latents = 192, or per part 64), Zc condition width (the transformer's output), W width.

Structure (MAR's): t -> 256-d sinusoidal features (cos half, then sin half) -> Linear -> SiLU -> Linear;
c -> Linear; y = t_emb + c_emb. x -> Linear(C, W), then ``depth`` residual blocks
``x + gate * MLP(modulate(LN(x), shift, scale))`` with (shift, scale, gate) = Linear(SiLU(y)), then DiT's
final layer (LN without affine, adaLN shift/scale, Linear to C or 2C with learned variance). The adaLN
projections and the output layer start at zero, so the head outputs 0 at initialisation.

Parameter names follow MAR's state_dict (``net.`` prefix stripped): ``time_embed.mlp.0`` (a MeanFlow head also
``interval_embed.mlp.0``),
``cond_embed``, ``input_proj``, ``res_blocks.{i}.in_ln``, ``res_blocks.{i}.mlp.{0,2}``,
``res_blocks.{i}.adaLN_modulation.1``, ``final_layer.linear``, ``final_layer.adaLN_modulation.1``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.errors import ModelFileError
from magjax.core.weights import torch_to_flax
from magjax.kernels import rows_dense
from magjax.models.configs import DiffLossConfig

_xavier = nn.initializers.xavier_uniform()
_zeros = nn.initializers.zeros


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
    """MAR's timestep embedder: sinusoidal features of a time (float32), then Dense-SiLU-Dense (``mlp_0``, ``mlp_2``) to
    ``width``."""

    width: int
    freq_dim: int = 256
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, t):
        """Times ``t`` [N] (step indices or network-scale floats) -> [N, width]."""
        normal = nn.initializers.normal(0.02)
        dense = lambda name: nn.Dense(self.width, kernel_init=normal, bias_init=_zeros, name=name, dtype=self.dtype)
        return dense("mlp_2")(nn.silu(dense("mlp_0")(timestep_features(t, self.freq_dim))))  # features in float32


class ResBlock(nn.Module):
    """``x + gate * MLP(modulate(LN(x), shift, scale))``, (shift, scale, gate) = Linear(SiLU(y)).
    ``modulation(y)`` depends on y only, so a sampler can compute it for all its steps at once."""

    width: int
    dtype: jnp.dtype = jnp.float32

    def setup(self):
        """Submodules under MAR's names: ``adaLN_modulation_1`` (zero-initialised), ``in_ln``, ``mlp_0``, ``mlp_2``."""
        dt = self.dtype
        self.adaLN_modulation_1 = nn.Dense(3 * self.width, kernel_init=_zeros, bias_init=_zeros, dtype=dt)
        self.in_ln = nn.LayerNorm(epsilon=1e-6, dtype=dt)
        self.mlp_0 = nn.Dense(self.width, kernel_init=_xavier, bias_init=_zeros, dtype=dt)
        self.mlp_2 = nn.Dense(self.width, kernel_init=_xavier, bias_init=_zeros, dtype=dt)

    def __call__(self, x, y):
        """``x`` [N, width] the token path, ``y`` [N, width] time + condition -> [N, width]."""
        return self.modulated(x, self.modulation(y))

    def modulation(self, y):
        """The block's adaLN shift / scale / gate of ``y`` [N, width] -> [N, 3 width] (computed once per chain by the
        sampler)."""
        return self.adaLN_modulation_1(nn.silu(y))

    def modulated(self, x, mod):
        """The block on ``x`` [N, width] with precomputed modulations ``mod`` [N, 3 width] -> [N, width]."""
        shift, scale, gate = jnp.split(mod, 3, axis=-1)
        h = _modulate(self.in_ln(x), shift, scale)
        return x + gate * self.mlp_2(nn.silu(self.mlp_0(h)))


class FinalLayer(nn.Module):
    """The head's output layer: LayerNorm without affine, adaLN shift / scale, Dense to ``out_dim`` (zero-initialised,
    as MAR's)."""

    width: int
    out_dim: int
    dtype: jnp.dtype = jnp.float32

    def setup(self):
        """Submodules under MAR's names: ``adaLN_modulation_1``, ``norm_final``, ``linear``."""
        dt = self.dtype
        self.adaLN_modulation_1 = nn.Dense(2 * self.width, kernel_init=_zeros, bias_init=_zeros, dtype=dt)
        self.norm_final = nn.LayerNorm(epsilon=1e-6, use_scale=False, use_bias=False, dtype=dt)
        self.linear = nn.Dense(self.out_dim, kernel_init=_zeros, bias_init=_zeros, dtype=dt)

    def __call__(self, x, y):
        """``x`` [N, width], ``y`` [N, width] -> [N, out_dim]."""
        return self.modulated(x, self.modulation(y))

    def modulation(self, y):
        """Shift / scale of ``y`` [N, width] -> [N, 2 width]."""
        return self.adaLN_modulation_1(nn.silu(y))

    def modulated(self, x, mod):
        """The layer on ``x`` [N, width] with precomputed modulations ``mod`` [N, 2 width] -> [N, out_dim]."""
        shift, scale = jnp.split(mod, 2, axis=-1)
        return self.linear(_modulate(self.norm_final(x), shift, scale))


class SimpleMLPAdaLN(nn.Module):
    """``(x [N, C], t [N] int, c [N, Zc]) -> [N, C or 2C]`` (eps, and the variance channels when learnt; a flow
    head's velocity, t its network time; a MeanFlow head's average velocity, ``interval`` [N] its interval).

    ``__call__`` = ``from_modulations(x, modulations(time_embedding(t) + condition_embedding(c)))``. A
    sampler that runs many steps on the same c computes everything that does not depend on x — the
    embeddings and the adaLN modulations of every step — once per chain, and per step only
    ``from_modulations`` (the same numbers as ``__call__``).
    """

    cfg: DiffLossConfig
    dtype: jnp.dtype = jnp.float32  # compute dtype; params float32, the output float32 (the loss's input)

    def setup(self):
        """Submodules under MAR's names: ``time_embed`` (and ``interval_embed`` for MeanFlow), ``cond_embed``,
        ``input_proj``, ``res_blocks_{i}``, ``final_layer``."""
        cfg, dt = self.cfg, self.dtype
        self.time_embed = TimestepEmbedder(cfg.width, cfg.freq_dim, dt)
        if cfg.process == "meanflow":  # the interval t - r of MeanFlow's (t, t - r) conditioning
            self.interval_embed = TimestepEmbedder(cfg.width, cfg.freq_dim, dt)
        self.cond_embed = nn.Dense(cfg.width, kernel_init=_xavier, bias_init=_zeros, dtype=dt)
        self.input_proj = nn.Dense(cfg.width, kernel_init=_xavier, bias_init=_zeros, dtype=dt)
        self.res_blocks = [ResBlock(cfg.width, dt) for _ in range(cfg.depth)]
        self.final_layer = FinalLayer(cfg.width, cfg.out_dim, dt)

    def __call__(self, x, t, c, interval=None):
        """``x`` [N, C] noisy tokens, ``t`` [N] network times, ``c`` [N, Zc] conditions, ``interval`` [N] (MeanFlow) ->
        [N, out_dim] float32."""
        return self.from_embedding(x, self.time_embedding(t, interval) + self.condition_embedding(c)).astype(jnp.float32)

    def time_embedding(self, t, interval=None):
        """[N] network timesteps -> [N, W]; a MeanFlow head adds its interval's embedding ([N] network-scale
        lengths t - r; None: 0, the instantaneous velocity)."""
        y = self.time_embed(t)
        if self.cfg.process == "meanflow":
            y = y + self.interval_embed(jnp.zeros_like(jnp.asarray(t, jnp.float32)) if interval is None else interval)
        return y

    def condition_embedding(self, c):
        """[N, Zc] -> [N, W]."""
        return self.cond_embed(c)

    def from_embedding(self, x, y):
        """x [N, C], y [N, W] (time + condition embedding) -> [N, C or 2C]."""
        return self.from_modulations(x, self.modulations(y))

    def modulations(self, y):
        """The adaLN (shift, scale, gate) of every block and the final layer's (shift, scale) from y [..., W]:
        a list of ``depth`` [..., 3W] and one [..., 2W]. They depend on t and c only, not on x: a DDPM chain
        computes them for all its steps in one pass over these weights (2/3 of the head's) instead of one
        pass per step."""
        return [blk.modulation(y) for blk in self.res_blocks] + [self.final_layer.modulation(y)]

    def from_modulations(self, x, mods):
        """x [N, C] and ``modulations(y)`` (each [N, .]) -> [N, C or 2C]."""
        h = self.input_proj(x)
        for blk, mod in zip(self.res_blocks, mods[:-1], strict=True):
            h = blk.modulated(h, mod)
        return self.final_layer.modulated(h, mods[-1])


def chain_weights(head: dict, kernel: bool) -> dict:
    """The head's x path (``from_modulations``'s weights) from its params ``head`` (``params["head"]``),
    materialised once per sampler call in the layouts a chain's products read fastest: every kernel transposed
    to [out, in] (torch's Linear layout; XLA:CPU's matrix-vector and few-row products read it faster than
    [in, out]) and, with ``kernel`` (a static choice: ``magjax.kernels.rows_dense.resolve``), packed for the CPU
    chain kernel, whose products ``from_modulations_t`` then make wherever the rows fit it.

    ``optimization_barrier`` keeps XLA from folding the copies back into the products; call this outside the
    chain's loop so they are made once per sampler call (a layout no product uses is dropped by XLA)."""
    depth = sum(name.startswith("res_blocks_") for name in head)
    def dense(p):
        out = {"kernel_t": jax.lax.optimization_barrier(p["kernel"].T), "bias": p["bias"]}
        if kernel and p["kernel"].dtype == jnp.float32:
            out["packed"] = jax.lax.optimization_barrier(rows_dense.pack(p["kernel"]))
        return out

    return {"input_proj": dense(head["input_proj"]),
            "blocks": [{"in_ln": head[f"res_blocks_{i}"]["in_ln"], "mlp_0": dense(head[f"res_blocks_{i}"]["mlp_0"]),
                        "mlp_2": dense(head[f"res_blocks_{i}"]["mlp_2"])} for i in range(depth)],
            "linear": dense(head["final_layer"]["linear"])}


GEMV_ROWS = 5  # without the chain kernel: up to this many rows, one matrix-vector product per row


def _dense_t(p: dict, x):
    """x [N, in] by a ``chain_weights`` dense. 1-16 rows go to the chain kernel where the weights are packed (it reads
    the kernel once per call); otherwise XLA:CPU's GEMM packs the kernel on every call, which a chain of a few
    rows pays at every step, and matrix-vector products stream it once per row instead, faster up to
    ``GEMV_ROWS`` rows (``scripts/bench/xpath.py``). N is static: the choice is made when the chain is traced."""
    if "packed" in p and rows_dense.usable(x.shape[0], x.dtype):
        return rows_dense.rows_dense(x, p["packed"], p["bias"])
    if x.shape[0] <= GEMV_ROWS:
        return jnp.stack([p["kernel_t"] @ x[i] for i in range(x.shape[0])]) + p["bias"]
    return jnp.einsum("ni,oi->no", x, p["kernel_t"]) + p["bias"]


def from_modulations_t(w: dict, x, mods):
    """``SimpleMLPAdaLN.from_modulations`` on ``chain_weights``: x [N, C], ``modulations(y)`` (each [N, .])
    -> [N, C or 2C] (the same numbers, up to float rounding)."""
    h = _dense_t(w["input_proj"], x)
    for blk, mod in zip(w["blocks"], mods[:-1], strict=True):
        shift, scale, gate = jnp.split(mod, 3, axis=-1)
        u = _modulate(nn.LayerNorm(epsilon=1e-6).apply({"params": blk["in_ln"]}, h), shift, scale)
        h = h + gate * _dense_t(blk["mlp_2"], nn.silu(_dense_t(blk["mlp_0"], u)))
    shift, scale = jnp.split(mods[-1], 2, axis=-1)
    return _dense_t(w["linear"], _modulate(nn.LayerNorm(epsilon=1e-6, use_scale=False, use_bias=False).apply({}, h), shift, scale))


def cfg_forward(apply_fn, x, t, c, cfg_scale, token_dim: int):
    """MAR's ``forward_with_cfg``: rows are [cond; uncond] halves sharing the first half's x; the eps
    channels are guided, uncond + s (cond - uncond), and copied to both halves; variance passes through."""
    half = x[: x.shape[0] // 2]
    out = apply_fn(jnp.concatenate([half, half], 0), t, c)
    eps, rest = out[:, :token_dim], out[:, token_dim:]
    cond, uncond = jnp.split(eps, 2, axis=0)
    guided = uncond + cfg_scale * (cond - uncond)
    return jnp.concatenate([jnp.concatenate([guided, guided], 0), rest], axis=1)


# ---------------------------------------------------------------------------------------------------
# MAR's DiffLoss state_dicts

class MarDiffLoss:
    """magjax's Flax denoiser with params converted from an upstream MAR DiffLoss state_dict.

    ``MarDiffLoss(state_dict)(x [N, C], t [N] int, c [N, Z]) -> [N, C or 2C]``; ``.config`` is the
    ``DiffLossConfig`` read off the tensor shapes, ``.params`` the Flax params.
    """

    def __init__(self, state_dict: Mapping, strip=("module.", "net.")):
        sd = {}
        for key, value in state_dict.items():
            for prefix in strip:
                if key.startswith(prefix):
                    key = key[len(prefix):]
            sd[key] = value
        try:
            width, token_dim = np.shape(sd["input_proj.weight"])
            cond_dim = np.shape(sd["cond_embed.weight"])[1]
            freq_dim = np.shape(sd["time_embed.mlp.0.weight"])[1]
            out_dim = np.shape(sd["final_layer.linear.weight"])[0]
        except KeyError as exc:
            raise ModelFileError(f"not a MAR DiffLoss state_dict: no {exc.args[0]!r} (keys look like net.input_proj.weight)") from None
        depth = len({k.split(".")[1] for k in sd if k.startswith("res_blocks.")})
        self.config = DiffLossConfig(token_dim=int(token_dim), cond_dim=int(cond_dim), width=int(width), depth=depth,
                                     learn_sigma=int(out_dim) == 2 * int(token_dim), freq_dim=int(freq_dim))
        self.model = SimpleMLPAdaLN(self.config)
        expected = jax.eval_shape(self.model.init, jax.random.key(0), np.zeros((1, token_dim), np.float32),
                                  np.zeros((1,), np.int32), np.zeros((1, cond_dim), np.float32))["params"]
        self.params = torch_to_flax(sd, expected=expected, strip_prefix="")
        self._apply = jax.jit(lambda p, x, t, c: self.model.apply({"params": p}, x, t, c))

    def __call__(self, x, t, c):
        """``x`` [N, C], ``t`` [N] int step indices, ``c`` [N, Z] -> [N, C or 2C], jitted."""
        return self._apply(self.params, x, t, c)


def mar_diffloss(state_dict: Mapping) -> MarDiffLoss:
    """An upstream MAR DiffLoss state_dict (``net.*`` keys accepted) -> callable ``f(x, t, c)``."""
    return MarDiffLoss(state_dict)
