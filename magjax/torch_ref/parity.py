"""``magjax parity``: every module's JAX output against its torch twin, at fixed seeds, in one table.

Each check builds the module small (the tests' sizes), gives it random weights, moves them to the torch
twin with ``magjax.core.weights.flax_to_torch`` (strict ``load_state_dict``), feeds both the same inputs and
the same injected randomness (noise, timesteps, masks, dropout flags) and compares in fp32.
Tolerances: 1e-5 for single modules, 1e-4 for composite ones (the project's rule), applied as
``|a - b| <= tol * (1 + |b|)`` elementwise. Needs the ``torch`` extra.
"""

from __future__ import annotations

import dataclasses
import json
import types
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import torch

from magjax.core.errors import MagjaxError
from magjax.core.parts import SPLITS
from magjax.core.weights import flax_to_torch, torch_to_flax
from magjax.generation.sampling import SamplerConfig, sample_with_draws, window_draws
from magjax.models import flow
from magjax.models.configs import DiffLossConfig, FusionConfig, LossWeights, MMAGConfig, MTAVAEConfig, VAEConfig
from magjax.models.diffloss import SimpleMLPAdaLN
from magjax.models.diffusion import Diffusion, space_timesteps
from magjax.models.fgd_encoder import emage_fgd_encoder
from magjax.models.fusion import Fusion
from magjax.models.hubert import HubertConfig, HubertModel, hubert_params
from magjax.models.mar import MMAG
from magjax.models.masking import training_mask
from magjax.models.motion_vae import MTAVAE
from magjax.models.vae_losses import mtavae_loss
from magjax.testing.random_params import normal_like
from magjax.torch_ref import diffloss as tdiff
from magjax.torch_ref import mmag as tmmag
from magjax.torch_ref import motion_vae as tvae
from magjax.torch_ref.diffloss import TorchDiffusion, TorchFlow
from magjax.torch_ref.fgd_encoder import VAESKConv
from magjax.torch_ref.sampling import sample_window
from magjax.train.configs import MMAGTrainConfig, OptimConfig
from magjax.train.mmag_task import MMAGTask
from magjax.train.optim import learning_rate, make_optimizer
from magjax.train.state import TrainState, make_step
from magjax.train.vae_task import MTAVAETask


@dataclasses.dataclass(frozen=True)
class Result:
    """One parity row: the check's name, the largest absolute and relative differences, the tolerance and whether it
    passed."""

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


def leafwise_scaled(ours, ref) -> tuple[np.ndarray, np.ndarray]:
    """Two pytrees of the same structure (gradients), each leaf divided by the largest magnitude of the
    reference's leaf, flattened and joined: every leaf is compared at its own scale, so a leaf whose
    gradients are small against the others' is checked as closely as the largest (a leaf the reference
    gives exactly zero keeps scale 1)."""
    a, b = [], []
    for g, r in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
        scale = float(np.abs(r).max(initial=0.0)) or 1.0
        a.append(np.ravel(np.asarray(g, np.float64)) / scale)
        b.append(np.ravel(np.asarray(r, np.float64)) / scale)
    return np.concatenate(a), np.concatenate(b)


_randomise = normal_like


def load_twin(twin, params):
    """The torch ``twin`` with the Flax ``params`` loaded (``flax_to_torch``; its constant buffers kept), in eval mode."""
    state = {k: torch.from_numpy(v) for k, v in flax_to_torch(params).items()}
    fixed = {k: v for k, v in twin.state_dict().items() if k not in state}  # constant buffers (FGD masks, pooling)
    twin.load_state_dict({**state, **fixed}, strict=True)
    return twin.eval()


#: The project's tolerances: single modules, and composite results (losses, gradients, whole models, steps).
TOL_SINGLE, TOL_COMPOSITE = 1e-5, 1e-4
#: The part-VAE shapes every stage-1 check runs (test sizes): name -> VAEConfig.
VAE_CASES = {
    "MTA-VAE part VAEs": VAEConfig(width=32, layers=2, latent_dim=8),
    "VQ-VAE part VAEs": VAEConfig(width=32, layers=2, quantize=True, variational=False, codebook_size=16),
    "MTA-VAE part VAEs, latent stride 4": VAEConfig(width=32, layers=3, latent_dim=8, stride=4),
    "MTA-VAE part VAEs, causal decoder": VAEConfig(width=32, layers=2, latent_dim=8, causal_decoder=True),
}


def _vae_case(vcfg: VAEConfig, seed: int, aligned: bool = False, b: int = 2, t: int = 16, split: str = "emage"):
    cfg = MTAVAEConfig(vae=vcfg, embed_dim=12, align_audio=aligned, align_text=aligned and not vcfg.quantize,
                       learn_temperature=aligned, parts=SPLITS[split])
    rng = np.random.default_rng(seed)
    batch = {p.name: rng.normal(size=(b, t, p.dim)).astype(np.float32) for p in cfg.specs}
    batch["clap_audio"], batch["clap_text"] = rng.normal(size=(2, b, 12)).astype(np.float32)
    noise = None if vcfg.quantize else {p: rng.normal(size=(b, t // vcfg.stride, vcfg.code_dim)).astype(np.float32)
                                        for p in cfg.parts}
    model = MTAVAE(cfg)
    # random weights from shapes alone (as every check does): compiling Flax's initialisers costs more than the check
    params = _randomise(jax.eval_shape(model.init, jax.random.key(seed), {p: batch[p] for p in cfg.parts}, noise)["params"], seed)
    return cfg, model, params, load_twin(tvae.MTAVAE(cfg), params), batch, noise


def _torch_tree(tree):
    return None if tree is None else {k: torch.from_numpy(np.asarray(v)) for k, v in tree.items()}


def check_vae(seed: int) -> list[Result]:
    """Each part VAE's reconstruction, latent and (VQ) code indices; and the MTA-VAE loss terms and every
    gradient, with both alignment terms and a learned temperature."""
    out = []
    for name, vcfg, split in [(name, vcfg, "emage") for name, vcfg in VAE_CASES.items()] + [
            ("MTA-VAE with the face (jaw + 100 coefficients, four parts)", VAE_CASES["MTA-VAE part VAEs"], "emage_face")]:
        cfg, model, params, twin, batch, noise = _vae_case(vcfg, seed, split=split)
        parts = {p: batch[p] for p in cfg.parts}
        ours = jax.jit(model.apply)({"params": params}, parts, noise)  # one program, not an eager op each
        with torch.no_grad():
            ref = twin(_torch_tree(parts), _torch_tree(noise))
        keys = [k for k in ("recon", "latent", "mu", "logvar", "z_m") if k in ref[cfg.parts[0]]]
        out.append(_compare(f"{name} ({', '.join(keys)})",
                            np.concatenate([np.asarray(ours[p][k]).ravel() for p in cfg.parts for k in keys]),
                            np.concatenate([ref[p][k].numpy().ravel() for p in cfg.parts for k in keys]), TOL_SINGLE))
        if "indices" in ref[cfg.parts[0]]:
            same = all(np.array_equal(np.asarray(ours[p]["indices"]), ref[p]["indices"].numpy()) for p in cfg.parts)
            out.append(Result(f"{name} (code indices)", 0.0 if same else float("inf"), 0.0 if same else float("inf"), 0.0, same))
    for name, split in (("MTA-VAE part VAEs", "emage"), ("VQ-VAE part VAEs", "emage"), ("MTA-VAE part VAEs", "emage_face")):
        cfg, model, params, twin, batch, noise = _vae_case(VAE_CASES[name], seed, aligned=True, b=4, split=split)
        label = name.split()[0] + (" with the face" if split == "emage_face" else "")
        kw = dict(parts=cfg.specs, weights=LossWeights(), align_audio=cfg.align_audio, align_text=cfg.align_text)
        loss_fn = lambda p: mtavae_loss(model.apply({"params": p}, {k: batch[k] for k in cfg.parts}, noise), batch, **kw)
        (loss, terms), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(params)
        tb = _torch_tree(batch)
        with torch.no_grad():
            ref_terms = tvae.mtavae_loss(twin.train()({p: tb[p] for p in cfg.parts}, _torch_tree(noise)), tb, **kw)[1]
        names = sorted(ref_terms)
        out.append(_compare(f"{label} loss terms (aligned, learned temperature)", [float(terms[k]) for k in names],
                            [float(ref_terms[k]) for k in names], TOL_COMPOSITE))
        # the gradients against the twin in float64: at its own scale a leaf of these deep random-weight TCNs
        # carries float32 rounding of ~1e-4 in either framework (the twin's float32 gradients are 1.0e-4 from its
        # float64 ones on the VQ-VAE's), so float32 against float32 would compare two roundings; against float64
        # it compares magjax's float32 with the exact values (6.7e-5 on that leaf)
        twin64, f64 = twin.double(), lambda tree: None if tree is None else {k: v.double() for k, v in _torch_tree(tree).items()}
        tb64 = f64(batch)
        ref_loss = tvae.mtavae_loss(twin64.train()({p: tb64[p] for p in cfg.parts}, f64(noise)), tb64, **kw)[0]
        ref_loss.backward()
        ref_grads = torch_to_flax({k: v.grad.float() for k, v in twin64.named_parameters()}, expected=params)
        ours_n, ref_n = leafwise_scaled(grads, ref_grads)
        out.append(_compare(f"{label} gradients (each leaf relative to its own largest, the twin in float64)", ours_n, ref_n,
                            TOL_COMPOSITE))
    return out


def check_diffloss(seed: int) -> list[Result]:
    """MAR's head (learned-range variance and eps-only), the cosine diffusion's q_sample, training loss,
    DDPM step (clipped x0, plain and respaced) and DDIM steps (eta 0 and 0.5), on injected t and noise."""
    rng = np.random.default_rng(seed)
    x, c = rng.normal(size=(12, 16)).astype(np.float32), rng.normal(size=(12, 24)).astype(np.float32)
    t, noise = rng.integers(0, 1000, size=12), rng.normal(size=(12, 16)).astype(np.float32)
    step = rng.normal(size=x.shape).astype(np.float32)
    tt, t_ = torch.from_numpy(t), lambda a: torch.from_numpy(np.array(a))
    res = []
    for learn_sigma in (True, False):
        cfg = DiffLossConfig(token_dim=16, cond_dim=24, width=32, depth=3, learn_sigma=learn_sigma)
        model = SimpleMLPAdaLN(cfg)
        params = _randomise(jax.eval_shape(model.init, jax.random.key(seed), x, t.astype(np.int32), c)["params"], seed)
        twin = load_twin(tdiff.SimpleMLPAdaLN(cfg), params)
        out = np.array(model.apply({"params": params}, x, t.astype(np.int32), c))
        with torch.no_grad():
            ref = twin(t_(x), tt, t_(c)).numpy()
        kind = "eps and variance" if learn_sigma else "eps only"
        res.append(_compare(f"diffusion head (SimpleMLPAdaLN, {kind})", out, ref, TOL_SINGLE))
        ours, tw = Diffusion.create(1000, learn_sigma=learn_sigma), tdiff.TorchDiffusion(1000, learn_sigma=learn_sigma)
        if learn_sigma:
            res.append(_compare("q_sample (cosine, 1000)", ours.q_sample(x, t, noise), tw.q_sample(t_(x), tt, t_(noise)).numpy(),
                                TOL_SINGLE))
        res.append(_compare(f"training loss ({'eps MSE + VB' if learn_sigma else 'eps MSE'})", ours.training_loss(out, x, t, noise),
                            tw.training_loss(t_(out), t_(x), tt, t_(noise)).numpy(), TOL_COMPOSITE))
        xt = np.array(ours.q_sample(x, t, noise))
        res.append(_compare(f"DDPM step (x0 clipped, {kind})", ours.p_sample(out, xt, t, step, 0.9, 5.0),
                            tw.p_sample(t_(out), t_(xt), tt, t_(step), 0.9, 5.0).numpy(), TOL_COMPOSITE))
    d50 = Diffusion.create(1000, respacing="50", learn_sigma=False)
    t50 = tdiff.TorchDiffusion(1000, learn_sigma=False, keep=space_timesteps(1000, "50"))
    res.append(_compare("DDPM step (respaced to 50)", d50.p_sample(out, x, t % 50, step, 1.0, 5.0),
                        t50.p_sample(t_(out), t_(x), t_(t % 50), t_(step), 1.0, 5.0).numpy(), TOL_COMPOSITE))
    d20 = Diffusion.create(1000, respacing="ddim20", learn_sigma=False)
    t20 = tdiff.TorchDiffusion(1000, learn_sigma=False, keep=space_timesteps(1000, "ddim20"))
    for eta in (0.0, 0.5):
        res.append(_compare(f"DDIM step (eta {eta:g}, respaced)", d20.ddim_sample(out, x, t % 20, step, eta, 5.0),
                            t20.ddim_sample(t_(out), t_(x), t_(t % 20), t_(step), eta, 5.0).numpy(), TOL_COMPOSITE))
    res += _flow_rows(seed, x, c, noise)
    return res


def _flow_rows(seed: int, x, c, noise) -> list[Result]:
    """The flow-matching head on path times, the straight path, the velocity loss and one Euler and one Heun step
    (``magjax.models.flow`` against ``TorchFlow``)."""
    t_ = lambda a: torch.from_numpy(np.array(a))
    u = np.random.default_rng(seed + 1).uniform(size=len(x)).astype(np.float32)
    cfg = DiffLossConfig(token_dim=16, cond_dim=24, width=32, depth=3, learn_sigma=False, process="flow")
    model = SimpleMLPAdaLN(cfg)
    params = _randomise(jax.eval_shape(model.init, jax.random.key(seed), x, u, c)["params"], seed)
    twin, tf = load_twin(tdiff.SimpleMLPAdaLN(cfg), params), TorchFlow(4)
    head = lambda xx, tm: np.array(model.apply({"params": params}, xx, tm, c))
    xt = np.array(flow.interpolate(x, u, noise))
    res = [_compare("flow path x_t = (1 - t) x0 + t noise", xt, tf.q_sample(t_(x), t_(u), t_(noise)).numpy(), TOL_SINGLE)]
    v = head(xt, np.array(flow.network_time(u)))
    with torch.no_grad():
        tv = twin(t_(xt), tf.network_time(t_(u)), t_(c)).numpy()
    res.append(_compare("flow head (SimpleMLPAdaLN on path times)", v, tv, TOL_SINGLE))
    res.append(_compare("flow training loss (velocity MSE)", flow.velocity_loss(v, x, noise),
                        tf.training_loss(t_(v), t_(x), t_(u), t_(noise)).numpy(), TOL_COMPOSITE))
    grid = flow.FlowSteps(4)
    at = lambda i: lambda xx: head(np.asarray(xx), np.full(len(x), np.array(grid.model_timesteps(i)), np.float32))
    with torch.no_grad():
        t_at = lambda i: lambda xx: twin(xx, tf.step_time(i).expand(len(x)), t_(c))
        res.append(_compare("flow Euler step", grid.euler(at(2)(xt), xt), tf.euler(t_at(2)(t_(xt)), t_(xt)).numpy(), TOL_COMPOSITE))
        res.append(_compare("flow Heun step", grid.heun(at(2)(xt), xt, at(1), False),
                            tf.heun(t_at(2)(t_(xt)), t_(xt), t_at(1), False).numpy(), TOL_COMPOSITE))
    # MeanFlow: the head fed the interval too, and its loss (the jvp target)
    cfg = dataclasses.replace(cfg, process="meanflow")
    model = SimpleMLPAdaLN(cfg)
    r = (u * np.random.default_rng(seed + 2).uniform(size=len(x))).astype(np.float32)
    params = _randomise(jax.eval_shape(model.init, jax.random.key(seed), x, u, c, u)["params"], seed)
    twin, tm = load_twin(tdiff.SimpleMLPAdaLN(cfg), params), TorchFlow(mean=True)
    m_time = lambda a: flow.network_time(a, flow.MEANFLOW_TIME_SCALE)
    ours = np.array(model.apply({"params": params}, xt, m_time(u), c, m_time(u - r)))
    with torch.no_grad():
        ref = twin(t_(xt), tm.network_time(t_(u)), t_(c), tm.network_time(t_(u - r))).numpy()
    res.append(_compare("MeanFlow head (SimpleMLPAdaLN on a time and an interval)", ours, ref, TOL_SINGLE))
    head = lambda xx, tt, rr: model.apply({"params": params}, xx, m_time(tt), c, m_time(tt - rr))
    _, du = jax.jvp(head, (jnp.asarray(xt), jnp.asarray(u), jnp.asarray(r)), (jnp.asarray(noise - x), jnp.ones(len(x)), jnp.zeros(len(x))))
    twin_head = lambda xx, tt, rr: twin(xx, tm.network_time(tt), t_(c), tm.network_time(tt - rr))
    target = (noise - x) - (u - r)[:, None] * np.array(du)
    res.append(_compare("MeanFlow target v - (t - r) du/dt (jvp through the head)", target,
                        tm.meanflow_target(twin_head, t_(x), t_(noise), t_(u), t_(r)).numpy(), TOL_COMPOSITE))
    # the weighted loss (err / (err + c), ~1 per row) is judged by its gradients: check_train's MeanFlow rows
    return res


def check_mmag(seed: int) -> list[Result]:
    """The fusion block (HGAT with and without HuBERT and text, and the MLP of "w/o HGAT"), and the MMAG
    transformer (full and windowed attention) with an injected mask and condition dropout, and its head."""
    t_ = lambda a: None if a is None else torch.from_numpy(np.array(a))
    rng = np.random.default_rng(seed)
    low, hub = rng.normal(size=(3, 10, 5)).astype(np.float32), rng.normal(size=(3, 10, 10)).astype(np.float32)
    words = rng.integers(0, 30, size=(3, 10))
    res = []
    for name, kind, hubert, text in (("fusion block (HGAT, no HuBERT, no text)", "hgat", 0, False),
                                     ("fusion block (MLP)", "mlp", 10, True)):
        fcfg = FusionConfig(kind=kind, width=16, low_dim=5, hubert_dim=hubert, text=text, vocab_size=30, text_dim=8, heads=2,
                            local_window=3)
        args = (low, hub if hubert else None, words if text else None)
        params = _randomise(jax.eval_shape(Fusion(fcfg).init, jax.random.key(seed), *args)["params"], seed)
        twin = load_twin(tmmag.Fusion(fcfg), params)
        with torch.no_grad():
            ref = twin(*map(t_, args)).numpy()
        res.append(_compare(name, jax.jit(Fusion(fcfg).apply)({"params": params}, *args), ref, TOL_COMPOSITE))
    tokens = rng.normal(size=(3, 10, 12)).astype(np.float32)
    mask = np.asarray(training_mask(jax.random.key(seed), 3, 10, n_seed=2))
    speaker, drop = np.asarray([0, 3, 1]), np.asarray([False, True, False])
    for window in (0, 2):
        fusion = FusionConfig(width=16, low_dim=5, hubert_dim=10, text=True, vocab_size=30, text_dim=8, heads=2, local_window=3)
        cfg = MMAGConfig(token_dim=12, length=10, width=24, enc_depth=2, dec_depth=2, heads=3, buffer=3, num_speakers=4,
                         fusion=fusion, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=True), attn_window=window)
        model = MMAG(cfg)
        init = lambda k: model.init(k, tokens, mask, low, hub, words, speaker, drop, method=MMAG.init_all)
        params = _randomise(jax.eval_shape(init, jax.random.key(seed))["params"], seed)
        twin = load_twin(tmmag.MMAG(cfg), params)
        apply = jax.jit(model.apply, static_argnames="method")
        cond = apply({"params": params}, low, hub, words, method=MMAG.condition)
        z = apply({"params": params}, tokens, mask, cond, speaker, drop)
        with torch.no_grad():
            tcond = twin.condition(t_(low), t_(hub), t_(words))
            tz = twin(t_(tokens), t_(mask), tcond, t_(speaker), t_(drop)).numpy()
            # MAR's visible-only encoder against every position key-masked, on rows of unequal visible counts
            # (the twin's padded path: row 0 shows one token more) and on the training mask's equal ones
            uneven = mask.copy()
            uneven[0, np.flatnonzero(uneven[0])[0]] = False
            both = [(twin(t_(tokens), t_(m), tcond, t_(speaker), t_(drop)).numpy(),
                     twin(t_(tokens), t_(m), tcond, t_(speaker), t_(drop), visible_only=False).numpy()) for m in (mask, uneven)]
        suffix = "" if not window else f", attn_window {window}"
        res.append(_compare(f"torch twin: visible-only encoder = every position key-masked{suffix}",
                            np.concatenate([a.ravel() for a, _ in both]), np.concatenate([b.ravel() for _, b in both]), TOL_SINGLE))
        if not window:
            res.append(_compare("fusion block (HGAT)", cond, tcond.numpy(), TOL_COMPOSITE))
            n = 30
            x, t = rng.normal(size=(n, 12)).astype(np.float32), rng.integers(0, 1000, size=n)
            out = apply({"params": params}, x, t.astype(np.int32), np.asarray(z).reshape(n, -1), method=MMAG.denoise)
            with torch.no_grad():
                tout = twin.denoise(t_(x), t_(t), torch.from_numpy(tz.reshape(n, -1))).numpy()
            res.append(_compare("MMAG diffusion head on the transformer's z", out, tout, TOL_COMPOSITE))
        res.append(_compare(f"MMAG transformer (injected mask, dropout{suffix})", z, tz, TOL_COMPOSITE))
    args = (mask, low, hub, words, speaker, drop)
    # part hints: hidden tokens with some parts given enter the encoder with those channels and their flags
    cfg = dataclasses.replace(cfg, part_hints=True, attn_window=0)
    res.append(_compare("MMAG transformer with part hints (given parts of hidden tokens)",
                        *_part_hints_pair(cfg, seed, tokens, rng.random((3, 10, 3)) < 0.4, *args), TOL_COMPOSITE))
    # four parts (the body's three and the face) of 4 channels each, the face given on some hidden tokens
    given = np.zeros((3, 10, 4), bool)
    given[..., 3] = rng.random((3, 10)) < 0.5
    res.append(_compare("MMAG transformer, four parts (the face given on hidden tokens)",
                        *_part_hints_pair(dataclasses.replace(cfg, token_dim=16, n_parts=4), seed,
                                          rng.normal(size=(3, 10, 16)).astype(np.float32), given, *args), TOL_COMPOSITE))
    return res


def _part_hints_pair(cfg: MMAGConfig, seed: int, tokens, given, mask, low, hub, words, speaker, drop):
    """(magjax's, the twin's) transformer output for a part-hints model on random weights, ``given`` [B, L, parts]."""
    t_ = lambda a: torch.from_numpy(np.array(a))
    model = MMAG(cfg)
    init = lambda k: model.init(k, tokens, mask, low, hub, words, speaker, drop, method=MMAG.init_all)
    params = _randomise(jax.eval_shape(init, jax.random.key(seed))["params"], seed)
    twin = load_twin(tmmag.MMAG(cfg), params)
    apply = jax.jit(model.apply, static_argnames="method")
    cond = apply({"params": params}, low, hub, words, method=MMAG.condition)
    z = apply({"params": params}, tokens, mask, cond, speaker, drop, given=given)
    with torch.no_grad():
        tz = twin(t_(tokens), t_(mask), twin.condition(t_(low), t_(hub), t_(words)), t_(speaker), t_(drop), given=t_(given)).numpy()
    return z, tz


def _sampler_model(cfg: MMAGConfig, tokens, inputs, seed: int):
    """(the sampler's view of an MMAG of ``cfg``: its module, config and the training diffusion; random params at
    scale 0.2; their torch twin) for windows of ``tokens`` [B, L, C] with ``inputs`` (low, hubert, words, speaker)."""
    tcfg = MMAGTrainConfig()  # the sampler reads a GestureModel's module, config and diffusion, no more
    task = types.SimpleNamespace(module=MMAG(cfg), cfg=cfg, diffusion_steps=tcfg.diffusion_steps, schedule=tcfg.schedule)
    b, l = tokens.shape[:2]
    init = lambda k: task.module.init(k, tokens, np.zeros((b, l), bool), *inputs, np.zeros(b, bool), method=MMAG.init_all)
    params = _randomise(jax.eval_shape(init, jax.random.key(seed))["params"], seed, scale=0.2)
    return task, params, load_twin(tmmag.MMAG(cfg), params)


def check_sampler(seed: int) -> list[Result]:
    """The whole window sampler (transformer rounds, per-round DDPM/DDIM chains on the revealed tokens,
    guidance) on identical draws: magjax's jitted static-shape sampler vs the torch reference's MAR loop."""
    res = []
    fusion = FusionConfig(width=16, low_dim=5, hubert_dim=6, text=True, vocab_size=20, text_dim=8, heads=2, local_window=3)
    cfg = MMAGConfig(token_dim=6, length=12, width=24, enc_depth=1, dec_depth=1, heads=3, buffer=2, num_speakers=3,
                     fusion=fusion, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=True), attn_window=4)
    rng = np.random.default_rng(seed)
    b, n_seed = 2, 2
    low, hub = rng.normal(size=(b, 12, 5)).astype(np.float32), rng.normal(size=(b, 12, 6)).astype(np.float32)
    words, speaker = rng.integers(0, 20, size=(b, 12)), np.asarray([0, 2])
    seed_tokens = rng.normal(size=(b, 12, 6)).astype(np.float32)
    task, params, twin = _sampler_model(cfg, seed_tokens, (low, hub, words, speaker), seed)
    t_ = lambda a: torch.from_numpy(np.array(a))
    for scfg, name in ((SamplerConfig(num_iter=4, diffusion_steps="8", temperature=0.9), "DDPM 8 steps, 4 rounds"),
                       (SamplerConfig(num_iter=3, diffusion_steps="ddim5", method="ddim", cfg=2.0), "DDIM 5 steps, CFG 2 linear")):
        draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed), b)))
        ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d))(params, draws)
        ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws).numpy()
        res.append(_compare(f"window sampler ({name})", ours, ref, TOL_COMPOSITE))
    # known tokens anywhere (gesture hints): rows with different free counts, guidance on
    scfg = SamplerConfig(num_iter=4, diffusion_steps="6", cfg=1.5)
    known = np.arange(12)[None].repeat(b, 0) < n_seed
    known[0, [5, 6, 9]] = True
    known[1, 3:11] = True
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 1), b), known))
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d, known))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws, known=known).numpy()
    res.append(_compare("window sampler (known tokens anywhere, DDPM 6 steps, CFG 1.5)", ours, ref, TOL_COMPOSITE))
    # given channels of hidden tokens (part hints, written back along each chain), DDIM
    scfg = SamplerConfig(num_iter=3, diffusion_steps="ddim5", method="ddim")
    channels = np.zeros((b, 12, 6), bool)
    channels[:, :, :2] = ~known[..., None]  # the first part's channels wherever the token is not wholly known
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 2), b), known))
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d, known,
                                                  channels))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws, known=known,
                        channels=channels).numpy()
    res.append(_compare("window sampler (given channels of hidden tokens, DDIM 5 steps)", ours, ref, TOL_COMPOSITE))
    # the same with a part_hints model, which also reads the given parts (whole parts: 2 channels each)
    task, params, twin = _sampler_model(dataclasses.replace(cfg, part_hints=True), seed_tokens, (low, hub, words, speaker), seed)
    scfg = SamplerConfig(num_iter=3, diffusion_steps="5", cfg=1.5)
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d, known,
                                                  channels))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws, known=known,
                        channels=channels).numpy()
    res.append(_compare("window sampler (part_hints model, given parts, DDPM 5 steps, CFG 1.5)", ours, ref, TOL_COMPOSITE))
    # four parts (the body's three and the face, 2 channels each): the face kept on hidden tokens, the body sampled
    cfg4 = dataclasses.replace(cfg, token_dim=8, n_parts=4, part_hints=True)
    seed4 = rng.normal(size=(b, 12, 8)).astype(np.float32)
    task, params, twin = _sampler_model(cfg4, seed4, (low, hub, words, speaker), seed)
    channels4 = np.zeros((b, 12, 8), bool)
    channels4[:, :, 6:] = ~known[..., None]
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 3), b), known))
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed4, d, known,
                                                  channels4))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed4), draws, known=known,
                        channels=channels4).numpy()
    res.append(_compare("window sampler, four parts (the face given, the body sampled, DDPM 5 steps, CFG 1.5)", ours, ref, TOL_COMPOSITE))
    # a flow-matching head: Euler with guidance; Heun with known tokens anywhere and given channels of hidden ones
    cfgf = dataclasses.replace(cfg, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=False, process="flow"))
    task, params, twin = _sampler_model(cfgf, seed_tokens, (low, hub, words, speaker), seed)
    scfg = SamplerConfig(num_iter=4, diffusion_steps="4", cfg=2.0)
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 4), b)))
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws).numpy()
    res.append(_compare("window sampler, flow head (Euler 4 steps, CFG 2 linear)", ours, ref, TOL_COMPOSITE))
    scfg = SamplerConfig(num_iter=3, diffusion_steps="3", method="heun", cfg=1.5)
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 5), b), known))
    ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d, known,
                                                  channels))(params, draws)
    ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws, known=known,
                        channels=channels).numpy()
    res.append(_compare("window sampler, flow head (Heun 3 steps, known tokens and given channels, CFG 1.5)", ours, ref, TOL_COMPOSITE))
    # a MeanFlow head: one step, and two with guidance and hints
    cfgm = dataclasses.replace(cfg, diffloss=DiffLossConfig(width=16, depth=2, learn_sigma=False, process="meanflow"))
    task, params, twin = _sampler_model(cfgm, seed_tokens, (low, hub, words, speaker), seed)
    for scfg, hinted, name in ((SamplerConfig(num_iter=4, diffusion_steps="1"), False, "1 step"),
                               (SamplerConfig(num_iter=3, diffusion_steps="2", cfg=1.5), True,
                                "2 steps, known tokens and given channels, CFG 1.5")):
        kn, ch = (known, channels) if hinted else (None, None)
        draws = jax.tree.map(np.asarray, window_draws(task, scfg, n_seed, jax.random.split(jax.random.key(seed + 6), b), kn))
        ours = jax.jit(lambda p, d: sample_with_draws(task, scfg, n_seed, p, low, hub, words, speaker, seed_tokens, d, kn,
                                                      ch))(params, draws)
        ref = sample_window(twin, scfg, n_seed, t_(low), t_(hub), t_(words), t_(speaker), t_(seed_tokens), draws, known=kn,
                            channels=ch).numpy()
        res.append(_compare(f"window sampler, MeanFlow head ({name})", ours, ref, TOL_COMPOSITE))
    return res


def check_fgd(seed: int) -> list[Result]:
    """The FGD evaluator: EMAGE's autoencoder (random weights) converted to magjax against its torch encoder on one
    window."""
    torch.manual_seed(seed)
    net = VAESKConv().eval()
    f = emage_fgd_encoder(net.state_dict())
    x = np.random.default_rng(seed).normal(size=(1, 64, 330)).astype(np.float32)
    with torch.no_grad():
        ref = net.map2latent(torch.from_numpy(x)).numpy()
    return [_compare("FGD evaluator (EMAGE AESKConv_240_100, converted)", f(x), ref, TOL_COMPOSITE)]


def check_hubert(seed: int) -> list[Result]:
    """magjax's Flax HuBERT (converted from transformers' state_dict) against transformers' HubertModel,
    both encoder layouts (base: post-LN + GroupNorm conv; large: pre-LN + LayerNorm convs)."""
    import transformers

    res = []
    for name, extra in (("base layout", {}), ("large layout", dict(do_stable_layer_norm=True, feat_extract_norm="layer", conv_bias=True))):
        kw = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=37, conv_dim=(16,) * 7,
                  num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=2, **extra)
        torch.manual_seed(seed)
        model = transformers.HubertModel(transformers.HubertConfig(**kw)).eval()
        cfg = HubertConfig(**kw)
        x = np.random.default_rng(seed).normal(size=(2, 6000)).astype(np.float32)
        with torch.no_grad():
            ref = np.stack([h.numpy() for h in model(torch.from_numpy(x), output_hidden_states=True).hidden_states])
        ours = np.stack(jax.jit(HubertModel(cfg).apply)({"params": hubert_params(model.state_dict(), cfg)}, x))
        res.append(_compare(f"HuBERT hidden states ({name}) vs transformers", ours, ref, TOL_COMPOSITE))
    return res


# ---------------------------------------------------------------------------------------------------
# Train-step parity: magjax's jitted step (make_step + make_optimizer) against a torch loop

TRAIN_STEPS = 3
TRAIN_OPTIM = dict(lr=1e-3, b1=0.9, b2=0.99, weight_decay=0.01, warmup_steps=1, schedule="cosine", total_steps=4,
                   grad_clip=1.0, ema_decay=0.9)


class TorchTrainer:
    """The torch side of a train step: AdamW (decoupled decay on every tensor, as optax.adamw), global-norm
    clipping with optax's rule (scale by clip / norm when norm > clip), the learning rate of the same
    schedule at each step, and the EMA update ``ema = d * ema + (1 - d) * params``."""

    def __init__(self, module, optim):

        self.module, self.optim, self.schedule = module, optim, learning_rate(optim)
        self.params = dict(module.named_parameters())
        self.opt = torch.optim.AdamW(self.params.values(), lr=optim.lr, betas=(optim.b1, optim.b2), eps=1e-8,
                                     weight_decay=optim.weight_decay)
        self.ema = {k: v.detach().clone() for k, v in self.params.items()}

    def step(self, step: int, loss_fn) -> float:
        """One training step of ``loss_fn()`` (a torch scalar): backward, optax's global-norm clip, AdamW at the
        schedule's rate, EMA; the loss."""
        self.opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        grads = [p.grad for p in self.params.values() if p.grad is not None]
        norm = torch.sqrt(sum((g.double() ** 2).sum() for g in grads))
        if self.optim.grad_clip > 0 and norm > self.optim.grad_clip:
            for g in grads:
                g.mul_(float(self.optim.grad_clip / norm))
        for group in self.opt.param_groups:
            group["lr"] = float(self.schedule(step))
        self.opt.step()
        with torch.no_grad():
            d = self.optim.ema_decay
            for k, p in self.params.items():
                self.ema[k].mul_(d).add_(p, alpha=1 - d)
        return float(loss.detach())


def _train_results(name, jax_params, jax_ema, losses, trainer, tol) -> list[Result]:

    ours, ours_ema = flax_to_torch(jax_params), flax_to_torch(jax_ema)
    keys = sorted(trainer.params)
    missing = [k for k in keys if k not in ours]
    if missing:
        raise KeyError(f"train-step parity: torch parameters with no JAX twin: {missing[:4]}")
    cat = lambda d: np.concatenate([np.asarray(d[k], np.float64).ravel() for k in keys])
    theirs = {k: v.detach().numpy() for k, v in trainer.params.items()}
    ema = {k: v.numpy() for k, v in trainer.ema.items()}
    return [_compare(f"{name}: loss at each of {TRAIN_STEPS} steps", [a for a, _ in losses], [b for _, b in losses], tol),
            _compare(f"{name}: params after {TRAIN_STEPS} AdamW steps", cat(ours), cat(theirs), tol),
            _compare(f"{name}: EMA params after {TRAIN_STEPS} steps", cat(ours_ema), cat(ema), tol)]


def _jax_trainer(loss_fn, params, optim):

    tx = make_optimizer(optim)
    return TrainState.create(params, tx), jax.jit(make_step(loss_fn, tx, optim.ema_decay))


def check_train(seed: int) -> list[Result]:
    """A few AdamW steps of MTA-VAE (all loss terms, contrastive alignment included) and of MMAG (frozen VAE
    latents, mask, condition dropout, repeated rows, diffusion loss with the hybrid VB term) from the same
    initial weights on the same batches with the same injected randomness, in magjax's jitted train step
    and in a torch loop over the torch reference. Tolerance 1e-4 (composite)."""

    optim = OptimConfig(**TRAIN_OPTIM)
    rng = np.random.default_rng(seed)
    tt = lambda a: torch.from_numpy(np.array(a))
    res = []

    # ---------------------------------------------------------------- stage 1
    vcfg = MTAVAEConfig(vae=VAEConfig(width=32, layers=2, latent_dim=8), embed_dim=12, align_audio=True, align_text=True)
    vtask = MTAVAETask(vcfg, LossWeights(kl=1e-2))
    batches = [{**{p.name: rng.normal(size=(4, 16, p.dim)).astype(np.float32) for p in vcfg.specs},
                "clap_audio": rng.normal(size=(4, 12)).astype(np.float32), "clap_text": rng.normal(size=(4, 12)).astype(np.float32)}
               for _ in range(TRAIN_STEPS)]
    params = _randomise(jax.eval_shape(vtask.init_params, jax.random.key(seed), batches[0]), seed)
    twin = load_twin(tvae.MTAVAE(vcfg), params).train()
    state, step = _jax_trainer(lambda p, f, b, k: vtask.loss_given(p, f, b, b["noise"]), params, optim)
    trainer, losses = TorchTrainer(twin, optim), []
    kw = dict(parts=vcfg.specs, weights=vtask.weights, align_audio=True, align_text=True)
    for i, batch in enumerate(batches):
        noise = jax.tree.map(np.asarray, vtask.draws(jax.random.fold_in(jax.random.key(seed), i), batch))
        state, metrics = step(state, None, {**batch, "noise": noise}, jax.random.key(0))
        tb = {k: tt(v) for k, v in batch.items()}
        ref = trainer.step(i, lambda: tvae.mtavae_loss(twin({p: tb[p] for p in vcfg.parts}, {p: tt(n) for p, n in noise.items()}), tb,
                                                       **kw)[0])
        losses.append((float(metrics["loss"]), ref))
    res += _train_results("MTA-VAE train step", state.params, state.ema_params, losses, trainer, TOL_COMPOSITE)

    # ---------------------------------------------------------------- stage 2 (on the stage-1 weights just trained)
    vae_params = state.params
    fusion = FusionConfig(width=16, low_dim=5, hubert_dim=6, text=True, vocab_size=20, text_dim=8, heads=2, local_window=3)
    batches = [{**{p: b[p] for p in vcfg.parts}, "mfcc": rng.normal(size=(4, 16, 3)).astype(np.float32),
                "onset_amp": rng.normal(size=(4, 16, 2)).astype(np.float32), "hubert": rng.normal(size=(4, 16, 6)).astype(np.float32),
                "word_ids": rng.integers(0, 20, size=(4, 16)).astype(np.int32), "speaker": rng.integers(0, 3, size=4).astype(np.int32)}
               for b in batches]
    heads = (("MMAG train step", DiffLossConfig(width=16, depth=2, learn_sigma=True), TorchDiffusion(1000, learn_sigma=True)),
             ("MMAG train step, flow head", DiffLossConfig(width=16, depth=2, learn_sigma=False, process="flow"), TorchFlow()),
             ("MMAG train step, MeanFlow head", DiffLossConfig(width=16, depth=2, learn_sigma=False, process="meanflow"),
              TorchFlow(mean=True)))
    for name, head, process in heads:
        res += _mmag_train_rows(name, head, process, vtask, vae_params, fusion, batches, optim, seed, rng)
    return res


def _mmag_train_rows(name, head, process, vtask, vae_params, fusion, batches, optim, seed, rng) -> list[Result]:
    """A few MMAG train steps with the per-token head ``head`` (its torch twin's loss ``process``): ``check_train``."""
    vcfg, tt = vtask.cfg, lambda a: torch.from_numpy(np.array(a))
    mcfg = MMAGConfig(token_dim=3 * vcfg.vae.code_dim, length=16, width=24, enc_depth=1, dec_depth=1, heads=3, buffer=2,
                      num_speakers=3, fusion=fusion, diffloss=head, attn_window=4)
    mtask = MMAGTask(mcfg, MMAGTrainConfig(diffusion_mul=2, cond_drop=0.3, text_drop=0.5, seed_frames=2), vtask, vae_params,
                    latent_scale=rng.uniform(0.5, 3.0, mcfg.token_dim), latent_shift=rng.normal(size=mcfg.token_dim) * 0.1,
                    feature_shift=rng.normal(size=fusion.low_dim), feature_scale=rng.uniform(0.2, 2.0, fusion.low_dim))
    params = _randomise(jax.eval_shape(mtask.init_params, jax.random.key(seed + 1), batches[0]), seed, scale=0.05)
    twin = load_twin(tmmag.MMAG(mcfg), params).train()
    vae_twin = load_twin(tvae.MTAVAE(vcfg), vae_params)
    state, step = _jax_trainer(lambda p, f, b, k: mtask.loss_given(p, f, b, b["draws"]), params, optim)
    trainer, losses = TorchTrainer(twin, optim), []

    torch_loss = lambda tb, d: tmmag.training_loss(twin, vae_twin, process, tb, d, parts=vcfg.parts, latent_scale=mtask.latent_scale,
                                                   latent_shift=mtask.latent_shift, feature_shift=mtask.feature_shift,
                                                   feature_scale=mtask.feature_scale, diffusion_mul=mtask.tcfg.diffusion_mul)

    for i, batch in enumerate(batches):
        draws = jax.tree.map(np.asarray, mtask.draws_of_shape(jax.random.fold_in(jax.random.key(seed), i), 4, 16))
        state, metrics = step(state, mtask.frozen, {**batch, "draws": draws}, jax.random.key(0))
        tb = {k: tt(v) for k, v in batch.items()}
        tb["word_ids"], tb["speaker"] = tb["word_ids"].long(), tb["speaker"].long()
        d = {k: tt(v) for k, v in draws.items()}
        d["t"] = d["t"] if head.process in ("flow", "meanflow") else d["t"].long()
        losses.append((float(metrics["loss"]), trainer.step(i, lambda: torch_loss(tb, d))))
    return _train_results(name, state.params, state.ema_params, losses, trainer, TOL_COMPOSITE)


CHECKS: dict[str, Callable[[int], list[Result]]] = {"vae": check_vae, "diffloss": check_diffloss, "mmag": check_mmag, "fgd": check_fgd,
                                                      "hubert": check_hubert, "sampler": check_sampler, "train": check_train}


def run(modules=None, seed: int = 0) -> list[Result]:
    """The rows of ``modules`` (names of ``CHECKS``; default all) at ``seed``."""
    unknown = [m for m in (modules or []) if m not in CHECKS]
    if unknown:
        raise MagjaxError(f"unknown parity modules {unknown}; choose from {', '.join(CHECKS)}")
    out = []
    for m in modules or CHECKS:
        out += CHECKS[m](seed)
    return out


def format_results(results: list[Result]) -> str:
    """The rows as a Markdown table: module, max abs / rel error, tolerance, pass or FAIL."""
    lines = ["| module | max abs error | max rel error | tolerance | result |", "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.module} | {r.max_abs:.2e} | {r.max_rel:.2e} | {r.tol:g} | {'pass' if r.ok else 'FAIL'} |")
    return "\n".join(lines)


def write_json(results: list[Result], path: str) -> None:
    """The rows as a JSON list of ``Result`` fields."""
    with open(path, "w") as fh:
        json.dump([dataclasses.asdict(r) for r in results], fh, indent=1)
