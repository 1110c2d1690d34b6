"""The train state pytree and the pure, jitted, sharded train step."""

from __future__ import annotations

from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax


@flax.struct.dataclass
class TrainState:
    """step: int32 scalar; params, ema_params: Flax params; opt_state: optax state."""

    step: jax.Array
    params: Any
    opt_state: Any
    ema_params: Any

    @classmethod
    def create(cls, params, tx: optax.GradientTransformation) -> "TrainState":
        return cls(jnp.zeros((), jnp.int32), params, tx.init(params), jax.tree.map(jnp.copy, params))


LossFn = Callable[[Any, Any, dict, jax.Array], tuple[jax.Array, dict]]


def make_step(loss_fn: LossFn, tx: optax.GradientTransformation, ema_decay: float):
    """The pure update ``step(state, frozen, batch, base_key) -> (state, metrics)``.

    ``frozen`` holds parameters that are inputs but not trained (stage 2's frozen VAE); it is an argument,
    not a constant baked into the compiled step, and it is not donated. The step's key is
    ``fold_in(base_key, state.step)``: randomness is a function of the step, so a resumed run draws what
    the uninterrupted one would have drawn.
    """

    def step(state: TrainState, frozen, batch: dict, base_key: jax.Array):
        key = jax.random.fold_in(base_key, state.step)
        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, frozen, batch, key)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        ema = optax.incremental_update(params, state.ema_params, 1.0 - ema_decay)
        metrics = dict(metrics, loss=loss, grad_norm=optax.tree.norm(grads), param_norm=optax.tree.norm(params),
                       update_norm=optax.tree.norm(updates))
        return state.replace(step=state.step + 1, params=params, opt_state=opt_state, ema_params=ema), metrics

    return step
