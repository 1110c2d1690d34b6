"""The train state pytree and the pure, jitted, sharded train step (with optional gradient accumulation)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import optax

LOSS_WEIGHT = "loss_weight"  # aux key: the loss's normaliser (e.g. hidden-token count); popped, never logged


@flax.struct.dataclass
class TrainState:
    """step: int32 scalar; params, ema_params: Flax params; opt_state: optax state."""

    step: jax.Array
    params: Any
    opt_state: Any
    ema_params: Any

    @classmethod
    def create(cls, params, tx: optax.GradientTransformation) -> TrainState:
        """Step 0, ``params``, the optimiser's state and an EMA copy of the params."""
        return cls(jnp.zeros((), jnp.int32), params, tx.init(params), jax.tree.map(jnp.copy, params))


LossFn = Callable[[Any, Any, dict, jax.Array], tuple[jax.Array, dict]]
DrawFn = Callable[[jax.Array, dict], Any]
LossGivenFn = Callable[[Any, Any, dict, Any], tuple[jax.Array, dict]]


def split_micro(tree, rows: int, k: int):
    """Leaves with a leading axis of ``rows * r`` (row-major: a batch row's ``r`` entries together) ->
    ``[k, rows * r / k, ...]``; micro-batch ``j`` holds batch rows ``j, j + k, j + 2k, ...``, so that a batch
    sharded in contiguous blocks over devices stays sharded the same way in every micro-batch."""

    def one(x):
        r = x.shape[0] // rows
        x = x.reshape(rows // k, k, r, *x.shape[1:]).swapaxes(0, 1)
        return x.reshape(k, rows // k * r, *x.shape[3:])

    return jax.tree.map(one, tree)


def _weighted_grads(loss_given: LossGivenFn, params, frozen, batch, draws, k: int, constrain):
    """sum_j w_j * (loss_j, grads_j, metrics_j) / sum_j w_j over ``k`` micro-batches in a ``lax.scan``
    (one micro-batch's activations live at a time). ``w_j`` is the loss's normaliser (``LOSS_WEIGHT`` in
    its aux, default 1): for a loss that is a sum over rows or tokens divided by their count, the result
    equals the loss and gradient of the whole batch."""
    rows = jax.tree.leaves(batch)[0].shape[0]
    micro = constrain(split_micro((batch, draws), rows, k))
    grad_fn = jax.value_and_grad(loss_given, has_aux=True)

    def body(acc, mb):
        (loss, aux), grads = grad_fn(params, frozen, *mb)
        aux = dict(aux)
        w = jnp.asarray(aux.pop(LOSS_WEIGHT, 1.0), jnp.float32)
        add = lambda a, x: a + w * x.astype(jnp.float32)
        return (acc[0] + w, add(acc[1], loss), jax.tree.map(add, acc[2], grads), jax.tree.map(add, acc[3], aux)), None

    _, aux_shape = jax.eval_shape(loss_given, params, frozen, *jax.tree.map(lambda x: x[0], micro))
    zeros = lambda t: jax.tree.map(lambda s: jnp.zeros(s.shape, jnp.float32), t)
    aux_shape = {n: v for n, v in aux_shape.items() if n != LOSS_WEIGHT}
    init = (jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32), zeros(params), zeros(aux_shape))
    (w, loss, grads, aux), _ = jax.lax.scan(body, init, micro)
    w = jnp.where(w > 0, w, 1.0)
    grads = jax.tree.map(lambda g, p: (g / w).astype(p.dtype), grads, params)
    return loss / w, jax.tree.map(lambda m: m / w, aux), grads


def make_step(loss_fn: LossFn, tx: optax.GradientTransformation, ema_decay: float, *, grad_accum: int = 1,
              draws: DrawFn | None = None, loss_given: LossGivenFn | None = None, micro_sharding=None,
              compute_sharding=None):
    """The pure update ``step(state, frozen, batch, base_key) -> (state, metrics)``.

    ``frozen`` holds parameters that are inputs but not trained (stage 2's frozen VAE); it is an argument,
    not a constant baked into the compiled step, and it is not donated. The step's key is
    ``fold_in(base_key, state.step)``: randomness is a function of the step, so a resumed run draws what
    the uninterrupted one would have drawn.

    ``grad_accum = K > 1``: one update from K micro-batches of ``B / K`` rows. The step's randomness is drawn
    once for the whole batch (``draws(key, batch)``: a pytree whose leaves lead with the batch rows) and
    split with the rows, so each micro-batch gets the masks / timesteps / noise the whole batch would have
    given it; ``loss_given(params, frozen, micro_batch, micro_draws)`` is the loss on those draws. Losses and
    gradients are combined with the loss's own normaliser (``LOSS_WEIGHT`` in the aux: MMAG's hidden-token
    count), so the update equals the one-batch update for every loss that is a mean over rows or tokens.
    In-batch contrastive terms (MTA-VAE's InfoNCE) see the micro-batch's negatives only. Metrics are
    averaged with the same weights. ``micro_sharding``: the sharding of one micro-batch's leaves, stacked
    (e.g. ``P(None, "data")``), so that each device keeps its own rows.

    ``compute_sharding``: the layout the loss computes with when the state is stored sharded (FSDP: the
    params are gathered to it, replicated, for the forward and backward passes; the gradient is
    reduce-scattered back into the state's layout by the update). None: the params as stored.
    """
    if grad_accum > 1 and (draws is None or loss_given is None):
        raise ValueError("gradient accumulation needs the task's draws and loss_given functions")
    constrain = (lambda t: jax.lax.with_sharding_constraint(t, micro_sharding)) if micro_sharding is not None else (lambda t: t)

    gather = (lambda p: jax.lax.with_sharding_constraint(p, compute_sharding)) if compute_sharding is not None else (lambda p: p)
    if compute_sharding is not None:
        loss_fn = (lambda f: lambda p, *a: f(gather(p), *a))(loss_fn)
        loss_given = None if loss_given is None else (lambda f: lambda p, *a: f(gather(p), *a))(loss_given)

    def loss_and_grads(params, frozen, batch, key):
        if grad_accum > 1:
            return _weighted_grads(loss_given, params, frozen, batch, draws(key, batch), grad_accum, constrain)
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, frozen, batch, key)
        metrics = dict(metrics)
        metrics.pop(LOSS_WEIGHT, None)
        return loss, metrics, grads

    def step(state: TrainState, frozen, batch: dict, base_key: jax.Array):
        key = jax.random.fold_in(base_key, state.step)
        loss, metrics, grads = loss_and_grads(state.params, frozen, batch, key)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = optax.incremental_update(params, state.ema_params, 1.0 - ema_decay)
        metrics = dict(metrics, loss=loss, grad_norm=optax.tree.norm(grads), param_norm=optax.tree.norm(params),
                       update_norm=optax.tree.norm(updates))
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state, ema_params=ema), metrics

    return step
