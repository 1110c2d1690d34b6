"""Gaussian diffusion for the per-token head (MAR's recipe: IDDPM/ADM as adapted by DiT).

Schedules are computed once in numpy float64 and used as float32 constants. Randomness is always an
argument (``t``, ``noise``), so the torch reference can be fed identical draws.

Dimension legend: N rows, C token channels. ``t`` indexes the (possibly respaced) diffusion; the network
is fed ``timestep_map[t]``, the original 0..T-1 index, as MAR does.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np


def cosine_betas(steps: int, max_beta: float = 0.999) -> np.ndarray:
    """IDDPM cosine schedule: alpha_bar(s) = cos^2(((s / T) + 0.008) / 1.008 * pi / 2)."""
    abar = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    return np.asarray([min(1 - abar((i + 1) / steps) / abar(i / steps), max_beta) for i in range(steps)], np.float64)


def linear_betas(steps: int) -> np.ndarray:
    """IDDPM's linear schedule of ``steps`` betas, scaled to 1000 steps' range (float64) [steps]."""
    scale = 1000 / steps
    return np.linspace(scale * 1e-4, scale * 0.02, steps, dtype=np.float64)


def space_timesteps(num_timesteps: int, spacing: str) -> list[int]:
    """IDDPM respacing: ``"100"`` (evenly strided, rounded), ``"10,20"`` (per section) or ``"ddim50"``."""
    if spacing.startswith("ddim"):
        want = int(spacing[4:])
        for stride in range(1, num_timesteps):
            if len(range(0, num_timesteps, stride)) == want:
                return list(range(0, num_timesteps, stride))
        raise ValueError(f"cannot take {want} equally spaced DDIM steps from {num_timesteps}")
    counts = [int(x) for x in spacing.split(",")]
    size_per, extra = divmod(num_timesteps, len(counts))
    start, steps = 0, []
    for i, count in enumerate(counts):
        size = size_per + (1 if i < extra else 0)
        if size < count:
            raise ValueError(f"cannot divide a section of {size} steps into {count}")
        stride = 1 if count <= 1 else (size - 1) / (count - 1)
        steps += [start + round(k * stride) for k in range(count)]
        start += size
    return sorted(set(steps))


@dataclasses.dataclass(frozen=True, eq=False)
class Diffusion:
    """Constants of one (respaced) diffusion, float64 numpy; ``learn_sigma``: learned-range variance
    (MAR default) else fixed "large" variance (DiT's choice when the variance is not learned)."""

    betas: np.ndarray
    timestep_map: np.ndarray
    learn_sigma: bool = True

    @classmethod
    def create(cls, steps: int = 1000, schedule: str = "cosine", respacing: str | None = None, learn_sigma: bool = True):
        """The diffusion of ``steps`` steps on the ``schedule`` (cosine or linear), respaced to IDDPM's ``respacing``
        (e.g. ``'50'``, ``'ddim25'``) when given; ``learn_sigma``: the head predicts the variance interpolation."""
        base = cosine_betas(steps) if schedule == "cosine" else linear_betas(steps) if schedule == "linear" else None
        if base is None:
            raise ValueError(f"unknown noise schedule {schedule!r} (cosine, linear)")
        if not respacing or respacing == str(steps):
            return cls(base, np.arange(steps), learn_sigma)
        keep = space_timesteps(steps, respacing)
        abar = np.cumprod(1.0 - base)
        betas, last = [], 1.0
        for i in keep:
            betas.append(1 - abar[i] / last)
            last = abar[i]
        return cls(np.asarray(betas, np.float64), np.asarray(keep), learn_sigma)

    @property
    def num_steps(self) -> int:
        """The (respaced) number of steps."""
        return len(self.betas)

    def __post_init__(self):
        b = self.betas
        abar = np.cumprod(1.0 - b)
        prev = np.append(1.0, abar[:-1])
        post_var = b * (1.0 - prev) / (1.0 - abar)
        c = {
            "alphas_cumprod": abar,
            "alphas_cumprod_prev": prev,
            "sqrt_alphas_cumprod": np.sqrt(abar),
            "sqrt_one_minus_alphas_cumprod": np.sqrt(1.0 - abar),
            "sqrt_recip_alphas_cumprod": np.sqrt(1.0 / abar),
            "sqrt_recipm1_alphas_cumprod": np.sqrt(1.0 / abar - 1),
            "posterior_variance": post_var,
            "posterior_log_variance_clipped": np.log(np.append(post_var[1], post_var[1:])) if len(b) > 1 else np.log(b),
            "posterior_mean_coef1": b * np.sqrt(prev) / (1.0 - abar),
            "posterior_mean_coef2": (1.0 - prev) * np.sqrt(1.0 - b) / (1.0 - abar),
            "log_betas": np.log(b),
            "fixed_large_log_variance": np.log(np.append(post_var[1], b[1:])) if len(b) > 1 else np.log(b),
        }
        object.__setattr__(self, "_c", c)

    def const(self, name: str):
        """A float64 schedule array as a float32 jnp constant."""
        return jnp.asarray(self._c[name], jnp.float32)

    def _at(self, name, t, ndim):
        v = self.const(name)[t]
        return v.reshape(v.shape + (1,) * (ndim - 1))

    def q_sample(self, x0, t, noise):
        """x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; x0, noise [N, C], t [N]."""
        return self._at("sqrt_alphas_cumprod", t, x0.ndim) * x0 + self._at("sqrt_one_minus_alphas_cumprod", t, x0.ndim) * noise

    def model_timesteps(self, t):
        """Indices the network sees (original 0..T-1 steps of a respaced diffusion)."""
        return jnp.asarray(self.timestep_map)[t]

    def model_intervals(self, t):
        """A diffusion head takes no interval input (a MeanFlow head's ``FlowSteps`` does): None."""
        return None

    def p_mean_variance(self, model_out, x_t, t, clip_x0: float = 0.0):
        """(mean, log variance, predicted x0) of p(x_{t-1} | x_t) from the network's eps (and variance) output.

        ``clip_x0 > 0`` clamps the predicted x0 to [-clip_x0, clip_x0] (IDDPM's ``clip_denoised`` with a
        range). Needed for small models: the cosine schedule's last step has abar ~ 2e-9, so x0 = (x_t -
        sqrt(1 - abar) eps) / sqrt(abar) multiplies the eps error by ~2e4 and an eps error of 0.1 gives
        |x0| in the thousands (measured on the tiny model; see BENCHMARKS.md)."""
        c = x_t.shape[-1]
        eps = model_out[..., :c]
        if self.learn_sigma:
            frac = (model_out[..., c:] + 1) / 2
            min_log = self._at("posterior_log_variance_clipped", t, x_t.ndim)
            max_log = self._at("log_betas", t, x_t.ndim)
            log_var = frac * max_log + (1 - frac) * min_log
        else:
            log_var = jnp.broadcast_to(self._at("fixed_large_log_variance", t, x_t.ndim), x_t.shape)
        x0 = self._at("sqrt_recip_alphas_cumprod", t, x_t.ndim) * x_t - self._at("sqrt_recipm1_alphas_cumprod", t, x_t.ndim) * eps
        if clip_x0:
            x0 = jnp.clip(x0, -clip_x0, clip_x0)
        mean = self._at("posterior_mean_coef1", t, x_t.ndim) * x0 + self._at("posterior_mean_coef2", t, x_t.ndim) * x_t
        return mean, log_var, x0

    def p_sample(self, model_out, x_t, t, noise, temperature: float = 1.0, clip_x0: float = 0.0):
        """One ancestral DDPM step (no noise at t = 0), noise scaled by ``temperature`` (MAR)."""
        mean, log_var, _ = self.p_mean_variance(model_out, x_t, t, clip_x0)
        nonzero = (t != 0).astype(x_t.dtype).reshape((-1,) + (1,) * (x_t.ndim - 1))
        return mean + nonzero * jnp.exp(0.5 * log_var) * noise * temperature

    def ddim_sample(self, model_out, x_t, t, noise, eta: float = 0.0, clip_x0: float = 0.0):
        """One DDIM step (IDDPM's ``ddim_sample``): x_{t-1} = sqrt(abar') x0 + sqrt(1 - abar' - s^2) eps + s noise,
        s = eta sqrt((1 - abar') / (1 - abar)) sqrt(1 - abar / abar'), eps re-derived from the (clipped) x0.
        eta = 0 is deterministic; the respaced ``timestep_map`` gives the strided DDIM chain."""
        _, _, x0 = self.p_mean_variance(model_out, x_t, t, clip_x0)
        nd = x_t.ndim
        eps = (self._at("sqrt_recip_alphas_cumprod", t, nd) * x_t - x0) / self._at("sqrt_recipm1_alphas_cumprod", t, nd)
        abar = self._at("alphas_cumprod", t, nd)
        abar_prev = self._at("alphas_cumprod_prev", t, nd)
        sigma = eta * jnp.sqrt((1 - abar_prev) / (1 - abar)) * jnp.sqrt(1 - abar / abar_prev)
        mean = x0 * jnp.sqrt(abar_prev) + jnp.sqrt(1 - abar_prev - sigma**2) * eps
        nonzero = (t != 0).astype(x_t.dtype).reshape((-1,) + (1,) * (nd - 1))
        return mean + nonzero * sigma * noise

    def eps_mse(self, model_out, noise):
        """Per-row mean over channels of (eps - eps_hat)^2 (paper eq. 5)."""
        return jnp.mean((noise - model_out[..., : noise.shape[-1]]) ** 2, axis=-1)

    def vb_bits(self, model_out, x0, x_t, t):
        """IDDPM's variational term per row, bits per dim, with the eps prediction frozen (it trains the
        variance only): KL(q(x_{t-1}|x_t,x0) || p) for t > 0, the discretised decoder NLL at t = 0."""
        c = x0.shape[-1]
        frozen = jnp.concatenate([jax.lax.stop_gradient(model_out[..., :c]), model_out[..., c:]], axis=-1)
        mean, log_var, _ = self.p_mean_variance(frozen, x_t, t)
        true_mean = self._at("posterior_mean_coef1", t, x0.ndim) * x0 + self._at("posterior_mean_coef2", t, x0.ndim) * x_t
        true_log_var = self._at("posterior_log_variance_clipped", t, x0.ndim)
        kl = 0.5 * (-1.0 + log_var - true_log_var + jnp.exp(true_log_var - log_var) + (true_mean - mean) ** 2 * jnp.exp(-log_var))
        kl = jnp.mean(kl, axis=-1) / math.log(2.0)
        nll = -jnp.mean(_discretized_gaussian_log_likelihood(x0, mean, 0.5 * log_var), axis=-1) / math.log(2.0)
        return jnp.where(t == 0, nll, kl)

    def training_loss(self, model_out, x0, t, noise):
        """Per-row loss: eps-MSE, plus the VB term when the variance is learnt (MAR's hybrid loss)."""
        loss = self.eps_mse(model_out, noise)
        if self.learn_sigma:
            loss = loss + self.vb_bits(model_out, x0, self.q_sample(x0, t, noise), t)
        return loss


def _approx_standard_normal_cdf(x):
    return 0.5 * (1.0 + jnp.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * x**3)))


def _discretized_gaussian_log_likelihood(x, means, log_scales):
    """ADM's likelihood of data in [-1, 1] discretised to 8 bits (MAR applies it to latents as well)."""
    centered = x - means
    inv_stdv = jnp.exp(-log_scales)
    cdf_plus = _approx_standard_normal_cdf(inv_stdv * (centered + 1.0 / 255.0))
    cdf_min = _approx_standard_normal_cdf(inv_stdv * (centered - 1.0 / 255.0))
    log_cdf_plus = jnp.log(jnp.clip(cdf_plus, 1e-12))
    log_one_minus_cdf_min = jnp.log(jnp.clip(1.0 - cdf_min, 1e-12))
    log_delta = jnp.log(jnp.clip(cdf_plus - cdf_min, 1e-12))
    return jnp.where(x < -0.999, log_cdf_plus, jnp.where(x > 0.999, log_one_minus_cdf_min, log_delta))
