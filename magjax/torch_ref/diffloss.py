"""Torch twin of ``magjax.models.diffloss`` and ``magjax.models.diffusion`` with MAR's key names
(LTH14/mar ``models/diffloss.py``: ``SimpleMLPAdaLN``; a MAR ``DiffLoss`` state_dict has them under ``net.``).
The schedule is recomputed here independently (numpy float64)."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn

from magjax.models.configs import DiffLossConfig


def _modulate(x, shift, scale):
    return x * (1 + scale) + shift


class TimestepEmbedder(nn.Module):
    """MAR's timestep embedder: sinusoidal features of a time, then Linear-SiLU-Linear (``mlp.0``, ``mlp.2``); twin of
    magjax.models.diffloss's."""

    def __init__(self, width, freq_dim=256):
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, width), nn.SiLU(), nn.Linear(width, width))

    @staticmethod
    def timestep_embedding(t, dim, max_period=10000):
        """Sinusoidal features of times ``t`` [N] -> [N, dim] (cos half, then sin half; a zero column for odd ``dim``).
        """
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
        args = t[:, None].float() * freqs[None]
        emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
        if dim % 2:
            emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
        return emb

    def forward(self, t):
        """Times ``t`` [N] (step indices or network-scale floats) -> embeddings [N, width]."""
        return self.mlp(self.timestep_embedding(t, self.freq_dim))


class ResBlock(nn.Module):
    """One adaLN residual block of MAR's head: LayerNorm, shift / scale from the condition, MLP, gated residual."""

    def __init__(self, width):
        super().__init__()
        self.in_ln = nn.LayerNorm(width, eps=1e-6)
        self.mlp = nn.Sequential(nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width))
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 3 * width))

    def forward(self, x, y):
        """``x`` [N, width] the token path, ``y`` [N, width] time + condition -> [N, width]."""
        shift, scale, gate = self.adaLN_modulation(y).chunk(3, dim=-1)
        return x + gate * self.mlp(_modulate(self.in_ln(x), shift, scale))


class FinalLayer(nn.Module):
    """The head's output layer: LayerNorm without affine, adaLN shift / scale, then Linear to ``out`` channels."""

    def __init__(self, width, out):
        super().__init__()
        self.norm_final = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.linear = nn.Linear(width, out)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))

    def forward(self, x, y):
        """``x`` [N, width], ``y`` [N, width] -> [N, out]."""
        shift, scale = self.adaLN_modulation(y).chunk(2, dim=-1)
        return self.linear(_modulate(self.norm_final(x), shift, scale))


class SimpleMLPAdaLN(nn.Module):
    """MAR's per-token denoiser (twin of magjax.models.diffloss.SimpleMLPAdaLN): the noisy token, its time and the
    transformer's condition in, the prediction out (eps and the variance channel for DDPM, a velocity for flow heads).
    """

    def __init__(self, cfg: DiffLossConfig):
        super().__init__()
        w = cfg.width
        self.time_embed = TimestepEmbedder(w, cfg.freq_dim)
        self.interval_embed = TimestepEmbedder(w, cfg.freq_dim) if cfg.process == "meanflow" else None
        self.cond_embed = nn.Linear(cfg.cond_dim, w)
        self.input_proj = nn.Linear(cfg.token_dim, w)
        self.res_blocks = nn.ModuleList([ResBlock(w) for _ in range(cfg.depth)])
        self.final_layer = FinalLayer(w, cfg.out_dim)

    def forward(self, x, t, c, interval=None):
        """``x`` [N, token_dim] noisy tokens, ``t`` [N] network-scale times, ``c`` [N, cond_dim] conditions,
        ``interval`` [N] (a MeanFlow head's) -> [N, out_dim]."""
        y = self.time_embed(t) + self.cond_embed(c)
        if self.interval_embed is not None:
            y = y + self.interval_embed(torch.zeros_like(t, dtype=torch.float32) if interval is None else interval)
        h = self.input_proj(x)
        for block in self.res_blocks:
            h = block(h, y)
        return self.final_layer(h, y)


class TorchDiffusion:
    """Cosine schedule, q_sample, p_sample and the (hybrid) training loss, in torch float32 on float64 constants."""

    def __init__(self, steps=1000, learn_sigma=True, keep=None):
        abar_f = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
        betas = np.array([min(1 - abar_f((i + 1) / steps) / abar_f(i / steps), 0.999) for i in range(steps)])
        if keep is not None:
            abar_full, new, last = np.cumprod(1 - betas), [], 1.0
            for i in keep:
                new.append(1 - abar_full[i] / last)
                last = abar_full[i]
            betas = np.array(new)
        self.timestep_map = torch.tensor(np.arange(steps) if keep is None else np.asarray(keep))
        abar = np.cumprod(1 - betas)
        prev = np.append(1.0, abar[:-1])
        pv = betas * (1 - prev) / (1 - abar)
        f = lambda a: torch.tensor(a, dtype=torch.float32)
        self.learn_sigma = learn_sigma
        self.abar, self.abar_prev = f(abar), f(prev)
        self.sqrt_abar, self.sqrt_1m_abar = f(np.sqrt(abar)), f(np.sqrt(1 - abar))
        self.sqrt_recip, self.sqrt_recipm1 = f(np.sqrt(1 / abar)), f(np.sqrt(1 / abar - 1))
        self.post_log_var = f(np.log(np.append(pv[1], pv[1:])))
        self.coef1, self.coef2 = f(betas * np.sqrt(prev) / (1 - abar)), f((1 - prev) * np.sqrt(1 - betas) / (1 - abar))
        self.log_betas = f(np.log(betas))
        self.fixed_large = f(np.log(np.append(pv[1], betas[1:])))

    def q_sample(self, x0, t, noise):
        """The forward process at steps ``t`` [N]: sqrt(abar) x0 + sqrt(1 - abar) noise, [N, C]."""
        return self.sqrt_abar[t][:, None] * x0 + self.sqrt_1m_abar[t][:, None] * noise

    def network_time(self, t):
        """The step index the head sees, of the respaced diffusion's steps ``t``."""
        return self.timestep_map[t]

    def p_mean_variance(self, out, x_t, t, clip_x0=0.0):
        """The posterior of the head's output ``out`` [N, 2C or C] at ``x_t`` [N, C], steps ``t`` [N]: (mean [N, C],
        log-variance [N, C], predicted x0 [N, C]); ``clip_x0`` clamps x0 when > 0."""
        c = x_t.shape[-1]
        eps = out[:, :c]
        if self.learn_sigma:
            frac = (out[:, c:] + 1) / 2
            log_var = frac * self.log_betas[t][:, None] + (1 - frac) * self.post_log_var[t][:, None]
        else:
            log_var = self.fixed_large[t][:, None].expand_as(x_t)
        x0 = self.sqrt_recip[t][:, None] * x_t - self.sqrt_recipm1[t][:, None] * eps
        if clip_x0:
            x0 = x0.clamp(-clip_x0, clip_x0)
        return self.coef1[t][:, None] * x0 + self.coef2[t][:, None] * x_t, log_var, x0

    def p_sample(self, out, x_t, t, noise, temperature=1.0, clip_x0=0.0):
        """One ancestral DDPM step from ``x_t`` [N, C] with the given ``noise`` [N, C] (none at t = 0), the noise scaled
        by ``temperature`` -> [N, C]."""
        mean, log_var, _ = self.p_mean_variance(out, x_t, t, clip_x0)
        nonzero = (t != 0).float()[:, None]
        return mean + nonzero * torch.exp(0.5 * log_var) * noise * temperature

    def ddim_sample(self, out, x_t, t, noise, eta=0.0, clip_x0=0.0):
        """IDDPM's ddim_sample."""
        x0 = self.p_mean_variance(out, x_t, t, clip_x0)[2]
        eps = (self.sqrt_recip[t][:, None] * x_t - x0) / self.sqrt_recipm1[t][:, None]
        abar, abar_prev = self.abar[t][:, None], self.abar_prev[t][:, None]
        sigma = eta * torch.sqrt((1 - abar_prev) / (1 - abar)) * torch.sqrt(1 - abar / abar_prev)
        mean = x0 * torch.sqrt(abar_prev) + torch.sqrt(1 - abar_prev - sigma**2) * eps
        return mean + (t != 0).float()[:, None] * sigma * noise

    def training_loss(self, out, x0, t, noise):
        """Per-row loss [N]: the eps MSE, plus IDDPM's variational bound (KL, or the discretised NLL at t = 0) when the
        head learns its variance."""
        c = x0.shape[-1]
        loss = ((noise - out[:, :c]) ** 2).mean(-1)
        if not self.learn_sigma:
            return loss
        x_t = self.q_sample(x0, t, noise)
        frozen = torch.cat([out[:, :c].detach(), out[:, c:]], dim=1)
        mean, log_var, _ = self.p_mean_variance(frozen, x_t, t)
        true_mean = self.coef1[t][:, None] * x0 + self.coef2[t][:, None] * x_t
        true_lv = self.post_log_var[t][:, None]
        kl = 0.5 * (-1.0 + log_var - true_lv + torch.exp(true_lv - log_var) + (true_mean - mean) ** 2 * torch.exp(-log_var))
        kl = kl.mean(-1) / math.log(2.0)
        cdf = lambda x: 0.5 * (1.0 + torch.tanh(math.sqrt(2.0 / math.pi) * (x + 0.044715 * x**3)))
        inv = torch.exp(-0.5 * log_var)
        cp, cm = cdf(inv * (x0 - mean + 1 / 255)), cdf(inv * (x0 - mean - 1 / 255))
        logp = torch.where(x0 < -0.999, cp.clamp(min=1e-12).log(),
                           torch.where(x0 > 0.999, (1 - cm).clamp(min=1e-12).log(), (cp - cm).clamp(min=1e-12).log()))
        nll = -logp.mean(-1) / math.log(2.0)
        return loss + torch.where(t == 0, nll, kl)


class TorchFlow:
    """Flow matching (rectified flow) in torch: the straight path x_t = (1 - t) x0 + t noise, the velocity target
    noise - x0, the head fed 1000 t (a MeanFlow head t); ``steps``: the sampler's grid, step i from (i + 1) / steps to i / steps.
    ``mean``: MeanFlow's head (fed the interval too; its loss ``meanflow_loss``)."""

    def __init__(self, steps: int = 1, mean: bool = False):
        self.steps, self.mean = steps, mean

    def step_interval(self, n: int):
        """A MeanFlow head's interval input on a step (its length at network scale), for n rows; None else."""
        return torch.full((n,), 1.0 / self.steps) if self.mean else None

    def meanflow_loss(self, head, x0, noise, t, r):
        """MeanFlow's adaptively weighted loss per row: ``head(x_t, t, r)`` the average velocity; its total time
        derivative along the path by ``torch.func.jvp`` (tangents v, 1, 0), held fixed in the target."""
        target = self.meanflow_target(head, x0, noise, t, r)
        err = ((head(self.q_sample(x0, t, noise), t, r)[:, : x0.shape[-1]] - target) ** 2).sum(-1)
        return err / (err.detach() + 1e-3)

    def meanflow_target(self, head, x0, noise, t, r):
        """v - (t - r) du/dt at x_t, without gradient: the MeanFlow identity's right-hand side."""
        x_t, v = self.q_sample(x0, t, noise), noise - x0
        with torch.no_grad():
            _, du_dt = torch.func.jvp(head, (x_t, t, r), (v, torch.ones_like(t), torch.zeros_like(r)))
            return v - (t - r)[:, None] * du_dt[:, : x0.shape[-1]]

    def q_sample(self, x0, t, noise):
        """The path at times ``t`` [N] (floats in [0, 1])."""
        return (1 - t)[:, None] * x0 + t[:, None] * noise

    def network_time(self, t):
        """The time a head sees for path times ``t`` [N]: 1000 t, or t for a MeanFlow head."""
        return (1.0 if self.mean else 1000.0) * t.float()  # a MeanFlow head's times unscaled

    def training_loss(self, out, x0, t, noise):
        """Per-row flow-matching loss [N]: the MSE of the predicted velocity against noise - x0."""
        return ((out[:, : x0.shape[-1]] - (noise - x0)) ** 2).mean(-1)

    # the sampler's grid: step index i (a long tensor or int)
    def start(self, i):
        """The path time at the start of sampler step ``i`` ((i + 1) / steps), a float32 tensor."""
        return torch.as_tensor((i + 1) / self.steps, dtype=torch.float32)

    def step_time(self, i):
        """The network-scale time of sampler step ``i``'s start."""
        return self.network_time(self.start(i))

    def level(self, x0, i, noise):
        """The path at the start of step i (where a given channel is written back before it)."""
        t = self.start(i)
        return (1 - t) * x0 + t * noise

    def euler(self, v, x):
        """One Euler step toward the data: x - v / steps, [N, C]."""
        return x - v / self.steps

    def heun(self, v, x, velocity_at_end, last: bool):
        """One Heun step: the Euler step, corrected by the velocity at its end (``velocity_at_end(x)``), except on the
        ``last`` step."""
        x_euler = self.euler(v, x)
        if last:
            return x_euler
        return x - (v + velocity_at_end(x_euler)) / (2 * self.steps)
