"""MAR's diffusion head and diffusion: the schedule's known values, sampling steps' properties and MAR's
DiffLoss state_dicts. Their parity with the torch twin is ``magjax parity``'s ``diffloss`` check
(tests/test_parity.py); the helpers here are that module's."""

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from magjax.core.errors import ModelFileError  # noqa: E402
from magjax.kernels import rows_dense  # noqa: E402
from magjax.models.configs import DiffLossConfig
from magjax.models.diffloss import (
    SimpleMLPAdaLN,
    cfg_forward,
    chain_weights,
    from_modulations_t,
    mar_diffloss,  # noqa: E402
    timestep_features,
)
from magjax.models.diffusion import Diffusion, cosine_betas, space_timesteps  # noqa: E402
from magjax.torch_ref import diffloss as tref  # noqa: E402
from magjax.torch_ref import parity  # noqa: E402

pytestmark = pytest.mark.torch
CFG = DiffLossConfig(token_dim=16, cond_dim=24, width=32, depth=3, learn_sigma=True)


def _random_params(cfg, seed=0):
    """Random values everywhere (init zeroes the adaLN and output layers), so that every path is exercised."""
    model = SimpleMLPAdaLN(cfg)
    shapes = jax.eval_shape(model.init, jax.random.key(seed), np.zeros((2, cfg.token_dim), np.float32), np.zeros(2, np.int32),
                            np.zeros((2, cfg.cond_dim), np.float32))["params"]
    return model, parity._randomise(shapes, seed, scale=0.2)


def _twin(cfg, params):
    return parity.load_twin(tref.SimpleMLPAdaLN(cfg), params)


def _inputs(n=12, seed=0, cfg=CFG):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, cfg.token_dim)).astype(np.float32), rng.integers(0, 1000, size=n).astype(np.int64),
            rng.normal(size=(n, cfg.cond_dim)).astype(np.float32), rng.normal(size=(n, cfg.token_dim)).astype(np.float32))


def test_schedule_known_values_and_respacing():
    b = cosine_betas(1000)
    abar = np.cumprod(1 - b)
    f = lambda s: np.cos((s + 0.008) / 1.008 * np.pi / 2) ** 2
    np.testing.assert_allclose(abar[:999], f(np.arange(1, 1000) / 1000) / f(0), rtol=1e-9)
    assert b.max() == 0.999 and b[0] > 0
    assert len(space_timesteps(1000, "100")) == 100 and space_timesteps(1000, "100")[:3] == [0, 10, 20]
    assert space_timesteps(1000, "100")[-1] == 999
    assert space_timesteps(1000, "ddim50") == list(range(0, 1000, 20))
    d = Diffusion.create(1000, respacing="100")
    assert d.num_steps == 100 and int(d.timestep_map[-1]) == 999
    # respaced alpha_bar equals the base alpha_bar at the kept steps
    np.testing.assert_allclose(np.asarray(d._c["alphas_cumprod"]), abar[d.timestep_map], rtol=1e-9)


def test_schedule_constants_match_twin():
    ours, twin = Diffusion.create(1000), tref.TorchDiffusion(1000)
    for name, ref in (("sqrt_alphas_cumprod", twin.sqrt_abar), ("posterior_log_variance_clipped", twin.post_log_var),
                      ("posterior_mean_coef1", twin.coef1), ("posterior_mean_coef2", twin.coef2)):
        np.testing.assert_allclose(np.asarray(ours.const(name)), ref.numpy(), rtol=1e-6, err_msg=name)


def test_timestep_features_match():
    """atol 1e-4, not 1e-5: the phases t * f reach 999 rad, where one float32 ulp is 6e-5 rad, and XLA's and
    torch's float32 exp give frequencies an ulp apart; small t match to 1e-6."""
    t = np.asarray([0, 1, 17, 999])
    ours = np.asarray(timestep_features(t, 256))
    ref = tref.TimestepEmbedder.timestep_embedding(torch.from_numpy(t), 256).numpy()
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-4)
    np.testing.assert_allclose(ours[:3], ref[:3], rtol=0, atol=1e-5)


def test_denoiser_starts_at_zero():
    cfg = CFG
    model = SimpleMLPAdaLN(cfg)
    x, t, c, _ = _inputs()
    params = model.init(jax.random.key(0), x, t.astype(np.int32), c)["params"]
    assert np.all(np.asarray(model.apply({"params": params}, x, t.astype(np.int32), c)) == 0)


def test_chain_weights_path_equals_the_module_and_the_twin():
    """The sampler's x path on [out, in] kernels gives the module's head output, and MAR's blocks' on the same
    embedding y (the twin's time embedding is compared in test_timestep_features_match)."""
    model, params = _random_params(CFG)
    x, t, c, _ = _inputs()
    ours = model.apply({"params": params}, x, t.astype(np.int32), c)
    y = model.apply({"params": params}, t.astype(np.int32), method=SimpleMLPAdaLN.time_embedding) + \
        model.apply({"params": params}, c, method=SimpleMLPAdaLN.condition_embedding)
    mods = model.apply({"params": params}, y, method=SimpleMLPAdaLN.modulations)
    kernel = rows_dense.resolve(None)
    path = jax.jit(lambda p, x, m: from_modulations_t(chain_weights(p, kernel), x, m))(params, x, mods)
    twin, ty = _twin(CFG, params), torch.from_numpy(np.array(y))  # a writable copy of the jax array
    with torch.no_grad():
        h = twin.input_proj(torch.from_numpy(x))
        for block in twin.res_blocks:
            h = block(h, ty)
        ref = twin.final_layer(h, ty).numpy()
    for name, b in (("module", ours), ("torch twin", ref)):  # the project's rule: |a - b| <= tol (1 + |b|)
        r = parity._compare(f"x path vs {name}", np.asarray(path), np.asarray(b), parity.TOL_SINGLE)
        assert r.ok, r
    assert np.abs(np.asarray(path)).max() > 0.1  # random weights everywhere: not a trivially zero output


def test_clip_x0_bounds_the_first_step():
    """At the first step of a 50-step respaced cosine chain (abar ~ 2e-9), an eps error of 0.1 moves the
    unclipped DDPM mean by ~0.1 / sqrt(alpha_t) ~ 70; with clip_x0 = 5 the step stays near the data range."""
    d = Diffusion.create(1000, respacing="50", learn_sigma=False)
    rng = np.random.default_rng(1)
    x0, eps = rng.normal(size=(64, 8)).astype(np.float32), rng.normal(size=(64, 8)).astype(np.float32)
    t = np.full(64, 49)
    x = np.asarray(d.q_sample(x0, t, eps))
    out = eps + 0.1 * rng.normal(size=eps.shape).astype(np.float32)
    zero = np.zeros_like(x)
    assert np.abs(np.asarray(d.p_sample(out, x, t, zero))).mean() > 20
    assert np.abs(np.asarray(d.p_sample(out, x, t, zero, clip_x0=5.0))).max() < 2


def test_ddim_eta0_recovers_x0_from_exact_eps():
    """With the true eps, deterministic DDIM returns the noised point's x0: at the last step (t = 0 of a
    respaced chain) the output is x0, up to float32 rounding of the ten steps (measured 2.5e-6)."""
    d = Diffusion.create(1000, respacing="ddim10", learn_sigma=False)
    rng = np.random.default_rng(0)
    x0, eps = rng.normal(size=(5, 4)).astype(np.float32), rng.normal(size=(5, 4)).astype(np.float32)
    x = np.asarray(d.q_sample(x0, np.full(5, 9), eps))
    for i in range(9, -1, -1):
        t = np.full(5, i)
        abar = d.const("alphas_cumprod")[i]
        true_eps = (x - np.sqrt(abar) * x0) / np.sqrt(1 - abar)
        x = np.asarray(d.ddim_sample(true_eps, x, t, np.zeros_like(x)))
    np.testing.assert_allclose(x, x0, atol=1e-5)


def test_cfg_forward_guides_eps_only():
    model, params = _random_params(CFG)
    x, t, c, _ = _inputs(n=8)
    apply = lambda xx, tt, cc: model.apply({"params": params}, xx, tt, cc)
    out = np.asarray(cfg_forward(apply, x, t.astype(np.int32), c, 3.0, CFG.token_dim))
    raw = np.asarray(apply(np.concatenate([x[:4], x[:4]]), t.astype(np.int32), c))
    guided = raw[4:, :16] + 3.0 * (raw[:4, :16] - raw[4:, :16])
    np.testing.assert_allclose(out[:4, :16], guided, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[4:, :16], guided, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[:, 16:], raw[:, 16:], rtol=1e-6)


def test_mar_diffloss_state_dict_converts():
    model, params = _random_params(CFG)
    net = _twin(CFG, params)
    sd = {f"net.{k}": v for k, v in net.state_dict().items()}  # as in a MAR DiffLoss checkpoint
    f = mar_diffloss(sd)
    assert f.config == CFG
    x, t, c, _ = _inputs()
    with torch.no_grad():
        ref = net(torch.from_numpy(x), torch.from_numpy(t), torch.from_numpy(c)).numpy()
    np.testing.assert_allclose(np.asarray(f(x, t.astype(np.int32), c)), ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())
    with pytest.raises(ModelFileError, match="not a MAR DiffLoss state_dict"):
        mar_diffloss({"encoder.weight": np.zeros((2, 2))})
