"""Flow matching for the per-token head: rectified flow, the few-step alternative to MAR's DDPM.

The head (``SimpleMLPAdaLN``, unchanged) predicts the velocity of the straight path between a token and noise:
x_t = (1 - t) x0 + t noise for t in [0, 1] (t = 1 pure noise), v = noise - x0 (Liu et al. 2022; Lipman et al.
2023; SiT and GestureLSM's convention). Training draws t uniformly and regresses v (MSE over the channels, per
row, as ``Diffusion.eps_mse``). Sampling integrates dx/dt = v from t = 1 to 0 in N equal steps, Euler or Heun
(``magjax.generation.sampling``). The network is fed ``TIME_SCALE * t``: the sinusoidal timestep features then
span the range they span for DDPM's integer steps 0..999.

``FlowSteps`` is an N-step sampling grid with the interface the sampler's chain reads of a ``Diffusion``:
step index i = N - 1 .. 0 integrates from t_i = (i + 1) / N down to i / N, ``model_timesteps(i)`` is the network
time at t_i and ``q_sample(x0, i, noise)`` the path's point at t_i (what a given channel is written back to
before step i). Randomness is an argument (t and the noise), so the torch twin can be fed identical draws.

Dimension legend: N rows, C token channels.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

TIME_SCALE = 1000.0


def interpolate(x0, t, noise):
    """The straight path's point x_t = (1 - t) x0 + t noise: x0, noise [N, C], t [N] in [0, 1]."""
    t = jnp.asarray(t, x0.dtype)[:, None]
    return (1.0 - t) * x0 + t * noise


def network_time(t):
    """[N] path times in [0, 1] -> the times the head's embedding is fed."""
    return TIME_SCALE * jnp.asarray(t, jnp.float32)


def velocity_loss(model_out, x0, noise):
    """Per-row mean over channels of (v_hat - (noise - x0))^2: model_out [N, C], x0, noise [N, C] -> [N]."""
    return jnp.mean((model_out[..., : x0.shape[-1]] - (noise - x0)) ** 2, axis=-1)


@dataclasses.dataclass(frozen=True)
class FlowSteps:
    """N equal Euler / Heun steps from t = 1 to t = 0 (module docstring)."""

    steps: int

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"a flow sampler takes at least one step, got {self.steps}")

    @property
    def num_steps(self) -> int:
        return self.steps

    @property
    def times(self) -> np.ndarray:
        """[N + 1] float64: t_i = i / N; step i goes from times[i + 1] to times[i]."""
        return np.arange(self.steps + 1, dtype=np.float64) / self.steps

    def model_timesteps(self, i):
        """Network times at the start of steps ``i`` (int [...])."""
        return network_time((jnp.asarray(i) + 1) / self.steps)

    def q_sample(self, x0, i, noise):
        """The path at the start of step i: x0, noise [N, C], i [N] int."""
        return interpolate(x0, (jnp.asarray(i, jnp.float32) + 1) / self.steps, noise)

    def euler(self, v, x):
        """One step: x [N, C] at t_i, v its velocity -> x at t_i - 1 / N."""
        return x - v / self.steps

    def heun(self, v, x, velocity_at_end, last):
        """One Heun step (the trapezoid of the velocities at both ends; Euler on the last step, where the end is
        t = 0): ``velocity_at_end(x_euler)`` evaluates the head there; ``last`` a bool (traced or not)."""
        x_euler = self.euler(v, x)
        v_end = velocity_at_end(x_euler)
        return jnp.where(last, x_euler, x - (v + v_end) / (2 * self.steps))
