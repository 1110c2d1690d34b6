"""``magjax parity``: every module's JAX output against its torch twin, at fixed seeds, in one table.

Each check builds the module small (the tests' sizes), gives it random weights, moves them to the torch
twin with ``magjax.convert.flax_to_torch`` (strict ``load_state_dict``), feeds both the same inputs and
the same injected randomness (noise, timesteps, masks, dropout flags) and compares in fp32.
Tolerances: 1e-5 for single modules, 1e-4 for composite ones (the project's rule), applied as
``|a - b| <= tol * (1 + |b|)`` elementwise. Needs the ``torch`` extra.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import numpy as np


@dataclasses.dataclass(frozen=True)
class Result:
    module: str
    max_abs: float
    max_rel: float
    tol: float
    ok: bool


def _compare(name, ours, ref, tol) -> Result:
    a, b = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    if a.shape != b.shape:
        return Result(name, float("inf"), float("inf"), tol, False)
    err = np.abs(a - b)
    ok = bool(np.all(err <= tol * (1.0 + np.abs(b))))
    return Result(name, float(err.max(initial=0.0)), float((err / (np.abs(b) + 1e-12)).max(initial=0.0)), tol, ok)


def _randomise(params, seed, scale=0.1):
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.key(seed), len(leaves))
    return jax.tree.unflatten(tree, [scale * jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)])


def _load(twin, params):
    import torch

    from magjax.convert import flax_to_torch

    state = {k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}
    fixed = {k: v for k, v in twin.state_dict().items() if k not in state}  # constant buffers (FGD masks, pooling)
    twin.load_state_dict({**state, **fixed}, strict=True)
    return twin.eval()


def check_vae(seed: int) -> list[Result]:
    import torch

    from magjax.body.parts import PART_DIMS
    from magjax.models.motion_vae import MTAVAE, MTAVAEConfig, VAEConfig
    from magjax.torch_ref import motion_vae as tref

    out = []
    for name, vcfg in (("MTA-VAE part VAEs", VAEConfig(width=32, layers=2, latent_dim=8)),
                       ("VQ-VAE part VAEs", VAEConfig(width=32, layers=2, quantize=True, variational=False, codebook_size=16))):
        cfg = MTAVAEConfig(vae=vcfg, embed_dim=12, align_audio=False, align_text=False)
        rng = np.random.default_rng(seed)
        parts = {p: rng.normal(size=(2, 16, PART_DIMS[p])).astype(np.float32) for p in cfg.parts}
        noise = None if vcfg.quantize else {p: rng.normal(size=(2, 16, 8)).astype(np.float32) for p in cfg.parts}
        model = MTAVAE(cfg)
        params = model.init(jax.random.key(seed), parts, noise)["params"]
        twin = _load(tref.MTAVAE(cfg), params)
        ours = model.apply({"params": params}, parts, noise)
        with torch.no_grad():
            ref = twin({k: torch.from_numpy(v) for k, v in parts.items()},
                       None if noise is None else {k: torch.from_numpy(v) for k, v in noise.items()})
        a = np.concatenate([np.asarray(ours[p]["recon"]).ravel() for p in cfg.parts])
        b = np.concatenate([ref[p]["recon"].numpy().ravel() for p in cfg.parts])
        out.append(_compare(name, a, b, 1e-5))
    return out


def check_diffloss(seed: int) -> list[Result]:
    import torch

    from magjax.diffusion import Diffusion
    from magjax.models.diffloss import DiffLossConfig, SimpleMLPAdaLN
    from magjax.torch_ref import diffloss as tref

    cfg = DiffLossConfig(token_dim=16, cond_dim=24, width=32, depth=3, learn_sigma=True)
    rng = np.random.default_rng(seed)
    x, c = rng.normal(size=(12, 16)).astype(np.float32), rng.normal(size=(12, 24)).astype(np.float32)
    t, noise = rng.integers(0, 1000, size=12), rng.normal(size=(12, 16)).astype(np.float32)
    model = SimpleMLPAdaLN(cfg)
    params = _randomise(model.init(jax.random.key(seed), x, t.astype(np.int32), c)["params"], seed)
    twin = _load(tref.SimpleMLPAdaLN(cfg), params)
    out = np.asarray(model.apply({"params": params}, x, t.astype(np.int32), c))
    with torch.no_grad():
        ref = twin(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(c)).numpy()
    res = [_compare("diffusion head (SimpleMLPAdaLN)", out, ref, 1e-5)]
    ours, tw = Diffusion.create(1000, learn_sigma=True), tref.TorchDiffusion(1000, learn_sigma=True)
    tt = torch.from_numpy(t)
    res.append(_compare("q_sample (cosine, 1000)", ours.q_sample(x, t, noise), tw.q_sample(torch.from_numpy(x), tt, torch.from_numpy(noise)).numpy(), 1e-5))
    xt = np.array(ours.q_sample(x, t, noise))
    res.append(_compare("training loss (eps MSE + VB)", ours.training_loss(out, x, t, noise),
                        tw.training_loss(torch.from_numpy(out), torch.from_numpy(x), tt, torch.from_numpy(noise)).numpy(), 1e-4))
    step = rng.normal(size=x.shape).astype(np.float32)
    res.append(_compare("DDPM step (x0 clipped)", ours.p_sample(out, xt, t, step, 0.9, 5.0),
                        tw.p_sample(torch.from_numpy(out), torch.from_numpy(xt), tt, torch.from_numpy(step), 0.9, 5.0).numpy(), 1e-4))
    from magjax.diffusion import space_timesteps

    d20, t20 = Diffusion.create(1000, respacing="ddim20", learn_sigma=False), tref.TorchDiffusion(1000, learn_sigma=False, keep=space_timesteps(1000, "ddim20"))
    ts = t % 20
    res.append(_compare("DDIM step (eta 0.5, respaced)", d20.ddim_sample(out[:, :16], x, ts, step, 0.5, 5.0),
                        t20.ddim_sample(torch.from_numpy(out[:, :16]), torch.from_numpy(x), torch.from_numpy(ts), torch.from_numpy(step), 0.5, 5.0).numpy(), 1e-4))
    return res


def check_mmag(seed: int) -> list[Result]:
    import torch

    from magjax.masking import training_mask
    from magjax.models.diffloss import DiffLossConfig
    from magjax.models.fusion import FusionConfig
    from magjax.models.mar import MMAG, MMAGConfig
    from magjax.torch_ref import mmag as tref

    res = []
    for window in (0, 2):
        fusion = FusionConfig(width=16, low_dim=5, hubert_dim=10, text=True, vocab_size=30, text_dim=8, heads=2, local_window=3)
        cfg = MMAGConfig(token_dim=12, length=10, width=24, enc_depth=2, dec_depth=2, heads=3, buffer=3, num_speakers=4,
                         fusion=fusion, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=True), attn_window=window)
        rng = np.random.default_rng(seed)
        low, hub = rng.normal(size=(3, 10, 5)).astype(np.float32), rng.normal(size=(3, 10, 10)).astype(np.float32)
        words = rng.integers(0, 30, size=(3, 10))
        tokens = rng.normal(size=(3, 10, 12)).astype(np.float32)
        mask = np.asarray(training_mask(jax.random.key(seed), 3, 10, n_seed=2))
        speaker, drop = np.asarray([0, 3, 1]), np.asarray([False, True, False])
        model = MMAG(cfg)
        params = _randomise(model.init(jax.random.key(seed), tokens, mask, low, hub, words, speaker, drop, method=MMAG.init_all)["params"], seed)
        twin = _load(tref.MMAG(cfg), params)
        cond = model.apply({"params": params}, low, hub, words, method=MMAG.condition)
        z = model.apply({"params": params}, tokens, mask, cond, speaker, drop)
        t_ = lambda a: torch.from_numpy(np.array(a))
        with torch.no_grad():
            tcond = twin.condition(t_(low), t_(hub), t_(words))
            tz = twin(t_(tokens), t_(mask), tcond, t_(speaker), t_(drop)).numpy()
        suffix = "" if not window else f", attn_window {window}"
        if not window:
            res.append(_compare("fusion block (HGAT)", cond, tcond.numpy(), 1e-4))
        res.append(_compare(f"MMAG transformer (injected mask, dropout{suffix})", z, tz, 1e-4))
    return res


def check_fgd(seed: int) -> list[Result]:
    import torch

    from magjax.convert import emage_fgd_encoder
    from magjax.torch_ref.fgd_encoder import VAESKConv

    torch.manual_seed(seed)
    net = VAESKConv().eval()
    f = emage_fgd_encoder(net.state_dict())
    x = np.random.default_rng(seed).normal(size=(1, 64, 330)).astype(np.float32)
    with torch.no_grad():
        ref = net.map2latent(torch.from_numpy(x)).numpy()
    return [_compare("FGD evaluator (EMAGE AESKConv_240_100, converted)", f(x), ref, 1e-4)]


CHECKS: dict[str, Callable[[int], list[Result]]] = {"vae": check_vae, "diffloss": check_diffloss, "mmag": check_mmag, "fgd": check_fgd}


def run(modules=None, seed: int = 0) -> list[Result]:
    try:
        import torch  # noqa: F401
    except ImportError:
        from magjax.errors import MagjaxError

        raise MagjaxError("magjax parity needs the torch reference: pip install 'magjax[torch]'") from None
    unknown = [m for m in (modules or []) if m not in CHECKS]
    if unknown:
        from magjax.errors import MagjaxError

        raise MagjaxError(f"unknown parity modules {unknown}; choose from {', '.join(CHECKS)}")
    out = []
    for m in modules or CHECKS:
        out += CHECKS[m](seed)
    return out


def format_results(results: list[Result]) -> str:
    lines = ["| module | max abs error | max rel error | tolerance | result |", "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.module} | {r.max_abs:.2e} | {r.max_rel:.2e} | {r.tol:g} | {'pass' if r.ok else 'FAIL'} |")
    return "\n".join(lines)
