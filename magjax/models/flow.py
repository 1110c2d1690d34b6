"""Flow matching for the per-token head: rectified flow and MeanFlow, the few-step alternatives to MAR's DDPM.

The head (``SimpleMLPAdaLN``, unchanged) predicts the velocity of the straight path between a token and noise:
x_t = (1 - t) x0 + t noise for t in [0, 1] (t = 1 pure noise), v = noise - x0 (Liu et al. 2022; Lipman et al.
2023; SiT and GestureLSM's convention). Training draws t uniformly and regresses v (MSE over the channels, per
row, as ``Diffusion.eps_mse``). Sampling integrates dx/dt = v from t = 1 to 0 in N equal steps, Euler or Heun
(``magjax.generation.sampling``). The network is fed ``TIME_SCALE * t``: the sinusoidal timestep features then
span the range they span for DDPM's integer steps 0..999.

MeanFlow (Geng et al. 2025) trains the head for the *average* velocity over an interval, u(x_t, r, t) =
1 / (t - r) * integral_r^t v(x_s, s) ds, fed the interval's length t - r through a second time embedding (the
(t, t - r) conditioning; both fed unscaled, ``MEANFLOW_TIME_SCALE``: the target below holds the head's time
derivative, which a 1000-fold time input would make 1000-fold). Its target comes from the MeanFlow identity u = v - (t - r) du/dt, du/dt
the total derivative along the path (``jax.jvp`` of the head with tangents (v, 1, 0) for (x_t, t, r)), held fixed
(stop-gradient), and the squared error is weighted adaptively, w = 1 / (err + c)^p (p = 1, c = 1e-3, the paper's).
Of the rows, ``MEANFLOW_RATIO`` draw r < t; the rest r = t, where the target is v (flow matching). Sampled with
one step x_0 = x_1 - u(x_1, 0, 1), or N: each step the average velocity over it, exact for a perfect u.

``FlowSteps`` is an N-step sampling grid with the interface the sampler's chain reads of a ``Diffusion``:
step index i = N - 1 .. 0 integrates from t_i = (i + 1) / N down to i / N, ``model_timesteps(i)`` is the network
time at t_i and ``q_sample(x0, i, noise)`` the path's point at t_i (what a given channel is written back to
before step i). Randomness is an argument (t and the noise), so the torch twin can be fed identical draws.

Dimension legend: N rows, C token channels.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

TIME_SCALE = 1000.0
MEANFLOW_TIME_SCALE = 1.0  # a MeanFlow head's t and t - r as they are: du/dt scales with the time input's scale


def interpolate(x0, t, noise):
    """The straight path's point x_t = (1 - t) x0 + t noise: x0, noise [N, C], t [N] in [0, 1]."""
    t = jnp.asarray(t, x0.dtype)[:, None]
    return (1.0 - t) * x0 + t * noise


def network_time(t, scale: float = TIME_SCALE):
    """[N] path times in [0, 1] -> the times the head's embedding is fed (a MeanFlow head's: ``MEANFLOW_TIME_SCALE``)."""
    return scale * jnp.asarray(t, jnp.float32)


def velocity_loss(model_out, x0, noise):
    """Per-row mean over channels of (v_hat - (noise - x0))^2: model_out [N, C], x0, noise [N, C] -> [N]."""
    return jnp.mean((model_out[..., : x0.shape[-1]] - (noise - x0)) ** 2, axis=-1)


MEANFLOW_RATIO = 0.25  # rows with r < t (MeanFlow's best ratio); the others r = t
ADAPTIVE_P, ADAPTIVE_C = 1.0, 1e-3


def meanflow_times(key, n: int, ratio: float = MEANFLOW_RATIO):
    """(t [n], r [n]), r <= t: two uniform draws ordered, and r set to t on all but ``ratio`` of the rows."""
    k_a, k_b, k_r = jax.random.split(key, 3)
    a, b = jax.random.uniform(k_a, (n,)), jax.random.uniform(k_b, (n,))
    t, r = jnp.maximum(a, b), jnp.minimum(a, b)
    return t, jnp.where(jax.random.uniform(k_r, (n,)) < ratio, r, t)


def meanflow_error(u, du_dt, x0, noise, t, r):
    """Per-row squared error of MeanFlow's head: u [N, C] its average velocity at (x_t, r, t), du_dt [N, C] its total
    time derivative along the path (held fixed), x0, noise [N, C], t, r [N] -> [N],
    ||u - stop_gradient(v - (t - r) du/dt)||^2 summed over the channels."""
    target = jax.lax.stop_gradient((noise - x0) - (t - r)[:, None] * du_dt)
    return jnp.sum((u[..., : x0.shape[-1]] - target) ** 2, axis=-1)


def adaptive_weighted(err):
    """MeanFlow's adaptive weighting of per-row errors [N]: err / stop_gradient((err + c)^p) (~1 per row while the
    error is far above c: each row's gradient normalised by its error)."""
    return err / jax.lax.stop_gradient((err + ADAPTIVE_C) ** ADAPTIVE_P)


def meanflow_loss(u, du_dt, x0, noise, t, r):
    """The per-row MeanFlow loss, ``adaptive_weighted(meanflow_error(...))`` -> [N]."""
    return adaptive_weighted(meanflow_error(u, du_dt, x0, noise, t, r))


@dataclasses.dataclass(frozen=True)
class FlowSteps:
    """N equal Euler / Heun steps from t = 1 to t = 0 (module docstring); ``mean``: a MeanFlow head's grid, whose
    head is also fed each step's length (``model_intervals``) and answers the average velocity over it."""

    steps: int
    mean: bool = False

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"a flow sampler takes at least one step, got {self.steps}")

    @property
    def num_steps(self) -> int:
        """The sampler's steps per chain."""
        return self.steps

    @property
    def times(self) -> np.ndarray:
        """[N + 1] float64: t_i = i / N; step i goes from times[i + 1] to times[i]."""
        return np.arange(self.steps + 1, dtype=np.float64) / self.steps

    @property
    def time_scale(self) -> float:
        """The factor from path time to the head's time input (1000, or 1 for a MeanFlow head)."""
        return MEANFLOW_TIME_SCALE if self.mean else TIME_SCALE

    def model_timesteps(self, i):
        """Network times at the start of steps ``i`` (int [...])."""
        return network_time((jnp.asarray(i) + 1) / self.steps, self.time_scale)

    def model_intervals(self, i):
        """A MeanFlow head's interval input at steps ``i`` (the step's length, 1 / N, at network scale); None else."""
        return network_time(jnp.full(jnp.shape(i), 1.0 / self.steps), self.time_scale) if self.mean else None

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
