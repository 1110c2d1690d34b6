"""The torch reference window sampler: MAR's ``sample_tokens`` loop over the torch MMAG twin.

Python loops over rounds and diffusion steps, and per round the tokens to reveal picked with MAR's
dynamic indexing (``z[mask_to_pred.nonzero()]``: exactly the round's count, no padding), so it checks
the static-shape choices of ``magjax.generation.sampling`` (a fixed K-slot slab, ``fori_loop``/``scan``) against
the plain algorithm. Draws are given (``magjax.generation.sampling.window_draws``' layout): slot j of round r uses
``x_T[r, :, j]`` and ``noise[r, t, :, j]``.
"""

from __future__ import annotations

import numpy as np
import torch

from magjax.models.diffusion import space_timesteps
from magjax.models.masking import hidden_counts
from magjax.torch_ref.diffloss import TorchDiffusion, TorchFlow

#: the twins of ``magjax.generation.sampling.STEP_METHODS``, by the same names: ``step(process, net, x, i, t, eps, scfg)``,
#: ``net(x, i)`` the head (guided) at step index i (an int here), t it as a [N] long tensor
STEP_METHODS = {
    "ddpm": lambda d, net, x, i, t, eps, scfg: d.p_sample(net(x, i), x, t, eps, scfg.temperature, scfg.clip_x0),
    "ddim": lambda d, net, x, i, t, eps, scfg: d.ddim_sample(net(x, i), x, t, eps, scfg.eta, scfg.clip_x0),
    "euler": lambda f, net, x, i, t, eps, scfg: f.euler(net(x, i), x),
    "heun": lambda f, net, x, i, t, eps, scfg: f.heun(net(x, i), x, lambda xe: net(xe, i - 1), i == 0),
}
DEFAULT_METHOD = {"ddpm": "ddpm", "flow": "euler", "meanflow": "euler"}


def sampler_process(process: str, steps: int, respacing: str, learn_sigma: bool):
    """The sampler's ``TorchDiffusion`` (respaced) or, for a flow head, its ``TorchFlow`` grid."""
    if process in ("flow", "meanflow"):
        return TorchFlow(int(respacing), mean=process == "meanflow")
    keep = None if not respacing or respacing == str(steps) else space_timesteps(steps, respacing)
    return TorchDiffusion(steps, learn_sigma=learn_sigma, keep=keep)


def cfg_forward(denoise, x, t, z, scale: float, c: int):
    """MAR's ``forward_with_cfg`` on [cond; uncond] halves sharing the first half's x (``denoise(x, t, z)``)."""
    half = x[: len(x) // 2]
    out = denoise(torch.cat([half, half]), t, z)
    eps, rest = out[:, :c], out[:, c:]
    cond, uncond = torch.split(eps, len(eps) // 2)
    guided = uncond + scale * (cond - uncond)
    return torch.cat([torch.cat([guided, guided]), rest], dim=1)


@torch.no_grad()
def sample_window(model, scfg, n_seed: int, low, hubert, word_ids, speaker, seed_tokens, draws, *, diffusion_steps: int = 1000,
                  known=None, channels=None, visible_only: bool = True):
    """Tokens [B, L, C] for one window. ``model``: ``magjax.torch_ref.mmag.MMAG``; ``scfg``: a
    ``magjax.generation.sampling.SamplerConfig``; ``draws``: ``{"orders" [B, L], "x_T" [R, B, K, C], "noise" [R, S, B, K, C]}``;
    ``known`` [B, L] bool: the given tokens of ``seed_tokens`` (default the first ``n_seed``). Each row reveals
    its own free tokens on the cosine schedule of their count (MAR's loop, one row at a time); ``channels``
    [B, L, C] bool: given channels of the other tokens, written back after every step at the level of the
    step it reaches (``q_sample`` with that step's noise), exactly after the last. ``visible_only``: the encoder
    over the visible tokens only (MAR's ``forward_mae_encoder``), else over every position key-masked (same tokens)."""
    cfg = model.cfg
    process = cfg.diffloss.process
    diffusion = sampler_process(process, diffusion_steps, scfg.diffusion_steps, cfg.diffloss.learn_sigma)
    flows = process in ("flow", "meanflow")
    steps = diffusion.steps if flows else len(diffusion.timestep_map)
    take = STEP_METHODS[scfg.method or DEFAULT_METHOD[process]]
    b, l, c = seed_tokens.shape
    orders = torch.from_numpy(np.array(draws["orders"], np.int64))
    x_T, noise = torch.from_numpy(np.array(draws["x_T"], np.float32)), torch.from_numpy(np.array(draws["noise"], np.float32))
    given = np.arange(l)[None].repeat(b, 0) < n_seed if known is None else np.array(known, bool)
    counts = [hidden_counts(scfg.num_iter, int(l - g.sum())) if g.sum() < l else np.zeros(scfg.num_iter + 1, np.int64) for g in given]
    cond = model.condition(low, hubert, word_ids)
    channels = None if channels is None else torch.from_numpy(np.array(channels, bool))
    hidden = torch.from_numpy(~given)
    tokens = torch.where(hidden[..., None], torch.zeros(()), seed_tokens)
    guided = scfg.cfg != 1.0
    no_drop = torch.zeros(b, dtype=torch.bool)
    parts_in = channels is not None and cfg.part_hints  # the model reads the given parts of hidden tokens
    for s in range(scfg.num_iter):
        tok_in, extra = tokens, {"visible_only": visible_only}
        if parts_in:
            tok_in = torch.where(channels & hidden[..., None], seed_tokens, tokens)
            extra["given"] = channels.reshape(b, l, cfg.n_parts, c // cfg.n_parts).all(-1) & hidden[..., None]
        if guided:
            extra = {k: v if k == "visible_only" else torch.cat([v, v]) for k, v in extra.items()}
            z = model(torch.cat([tok_in, tok_in]), torch.cat([hidden, hidden]), torch.cat([cond, cond]),
                      torch.cat([speaker, speaker]), torch.cat([no_drop, ~no_drop]), **extra)
        else:
            z = model(tok_in, hidden, cond, speaker, no_drop, **extra)
        tokens, hidden = tokens.clone(), hidden.clone()
        for row in range(b):
            n_next, r = int(counts[row][s + 1]), int(counts[row][s] - counts[row][s + 1])
            if r == 0:
                continue
            pos = orders[row, n_next : n_next + r]  # [r]: the hidden tokens of the highest remaining ranks
            zr = z[row, pos] if not guided else torch.cat([z[row, pos], z[b + row, pos]])
            scale = 1.0 + (scfg.cfg - 1.0) * (l - n_next) / l if scfg.cfg_schedule == "linear" else scfg.cfg
            x = x_T[s, row, :r]

            def net(x, i, zr=zr, scale=scale, r=r):  # the head at step index i
                tm = diffusion.step_time(i).expand(r) if flows else diffusion.network_time(torch.full((r,), i))
                iv = diffusion.step_interval(r) if flows else None
                if not guided:
                    return model.denoise(x, tm, zr, iv)
                iv2 = None if iv is None else torch.cat([iv, iv])
                return cfg_forward(lambda xx, tt, zz: model.denoise(xx, tt, zz, iv2), torch.cat([x, x]), torch.cat([tm, tm]), zr,
                                   scale, c)[:r]

            for t_ in range(steps - 1, -1, -1):
                t = torch.full((r,), t_, dtype=torch.long)
                eps = noise[s, t_, row, :r]
                x = take(diffusion, net, x, t_, t, eps, scfg)
                if channels is not None:
                    x0 = seed_tokens[row, pos]
                    if t_ == 0:
                        level = x0
                    elif flows:
                        level = diffusion.level(x0, t_ - 1, eps)
                    else:
                        level = diffusion.q_sample(x0, torch.full((r,), t_ - 1, dtype=torch.long), eps)
                    x = torch.where(channels[row, pos], level, x)
            tokens[row, pos] = x
            hidden[row, pos] = False
    return tokens
