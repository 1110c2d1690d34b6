"""The window sampler: its reveal schedule, its draws, and parity with the torch reference's MAR loop."""

import dataclasses
import functools
import types

import jax
import numpy as np
import pytest

from magjax.generation.sampling import SamplerConfig, make_window_sampler, reveal_slots, sample_with_draws, window_draws
from magjax.models import masking
from magjax.models.configs import DiffLossConfig, FusionConfig, MMAGConfig
from magjax.models.mar import MMAG
from magjax.train.configs import MMAGTrainConfig

_DIFFUSION = {k: getattr(MMAGTrainConfig(), k) for k in ("diffusion_steps", "schedule")}


def test_reveal_schedule_is_mars_float64_cosine():
    import math

    for num_iter in (1, 2, 3, 8, 16, 64):
        for free in (1, 3, 10, 60, 64, 256):
            counts = masking.hidden_counts(num_iter, free)
            mar = [free] + [0 if s + 1 >= num_iter else int(np.clip(np.floor(free * np.cos(math.pi / 2.0 * (s + 1) / num_iter)), 1, free))
                            for s in range(num_iter)]
            assert counts.tolist() == mar, (num_iter, free)
            traced = jax.jit(functools.partial(masking.unmask_schedule, num_iter=num_iter, free=free))
            assert [int(traced(s)) for s in range(num_iter)] == mar[1:]
    assert masking.hidden_counts(3, 10).tolist() == [10, 8, 5, 0]  # float32 would give 4 after round 2
    counts, k = reveal_slots(SamplerConfig(num_iter=16), 60)
    assert k == max(counts[:-1] - counts[1:]) and k < 60 // 4  # the slab is a small fraction of the window


@pytest.fixture(scope="module")
def tiny():
    fusion = FusionConfig(width=16, low_dim=3, hubert_dim=0, text=False, heads=2)
    cfg = MMAGConfig(token_dim=4, length=16, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=2,
                     fusion=fusion, diffloss=DiffLossConfig(width=16, depth=1, learn_sigma=False), attn_window=0)
    task = types.SimpleNamespace(module=MMAG(cfg), cfg=cfg, **_DIFFUSION)  # what the sampler reads of a GestureModel
    rng = np.random.default_rng(0)
    b = 2
    low = rng.normal(size=(b, 16, 3)).astype(np.float32)
    seed = rng.normal(size=(b, 16, 4)).astype(np.float32)
    spk = np.asarray([0, 1], np.int32)
    init = lambda k: task.module.init(k, seed, np.zeros((b, 16), bool), low, None, None, spk, np.zeros(b, bool), method=MMAG.init_all)
    noisy = lambda k: jax.tree.map(lambda p: p + 0.1 * jax.random.normal(jax.random.key(1), p.shape), init(k)["params"])  # non-zero gates
    params = jax.jit(noisy)(jax.random.key(0))  # one program, not a random draw compiled per leaf shape
    return task, params, low, spk, seed


@pytest.mark.parametrize("scfg", [SamplerConfig(num_iter=5, diffusion_steps="6"),
                                  SamplerConfig(num_iter=3, diffusion_steps="ddim4", method="ddim", cfg=2.5)])
def test_jitted_sampler_equals_its_materialised_draws(tiny, scfg):
    """``window_draws`` lists exactly what the jitted sampler draws from its key (so the torch reference can
    be fed it); seeds come back untouched and every free token is revealed."""
    task, params, low, spk, seed = tiny
    n_seed = 3
    guided = scfg.cfg != 1.0  # the batch check below runs once, on the plain sampler
    keys = jax.random.split(jax.random.key(7), 2)
    sample = make_window_sampler(task, scfg, n_seed)
    ours = sample(params, low, None, None, spk, seed, keys)
    draws = window_draws(task, scfg, n_seed, keys)
    again = jax.jit(lambda p: sample_with_draws(task, scfg, n_seed, p, low, None, None, spk, seed, draws))(params)
    # 1e-5 (simple parity): two XLA programs of one computation differ in fusion and FMA contraction, and
    # guidance (cfg 2.5) amplifies the rounding (seen: 1.9e-6 at -O0)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(again), rtol=1e-5, atol=1e-5)
    ours = np.asarray(ours)
    np.testing.assert_array_equal(ours[:, :n_seed], seed[:, :n_seed])
    assert np.all(np.abs(ours[:, n_seed:]).sum(-1) > 0) and np.all(np.isfinite(ours))
    other = sample(params, low, None, None, spk, seed, jax.random.split(jax.random.key(8), 2))
    assert np.abs(np.asarray(other)[:, n_seed:] - ours[:, n_seed:]).max() > 1e-3
    # each row is what it gets alone with its key: batching sequences does not change their draws
    for row in range(2) if not guided else ():
        alone = sample(params, low[row : row + 1], None, None, spk[row : row + 1], seed[row : row + 1], keys[row : row + 1])
        np.testing.assert_allclose(np.asarray(alone)[0], ours[row], rtol=1e-5, atol=1e-5)


def test_models_of_one_config_share_one_sampler_program(tiny):
    """One jitted sampler per static signature: another model object of the same config (a run loaded again) gets the
    same function, so it traces nothing again; other settings, another config or diffusion get their own. The params
    are an argument, never baked in: the shared function follows whichever params it is given."""
    task, params, low, spk, seed = tiny
    scfg, n_seed = SamplerConfig(num_iter=2, diffusion_steps="3"), 3
    model = lambda cfg=task.cfg, **kw: types.SimpleNamespace(module=MMAG(cfg), cfg=cfg, **{**_DIFFUSION, **kw})
    sample = make_window_sampler(task, scfg, n_seed)
    assert make_window_sampler(model(), scfg, n_seed) is sample
    assert make_window_sampler(task, scfg, n_seed, hinted=True) is not sample
    assert make_window_sampler(task, dataclasses.replace(scfg, num_iter=3), n_seed) is not sample
    assert make_window_sampler(task, scfg, n_seed + 1) is not sample
    assert make_window_sampler(model(dataclasses.replace(task.cfg, attn_window=2)), scfg, n_seed) is not sample
    assert make_window_sampler(model(diffusion_steps=500), scfg, n_seed) is not sample
    keys = jax.random.split(jax.random.key(3), 2)
    other = jax.tree.map(lambda p: 1.5 * p, params)
    a, b = (np.asarray(sample(p, low, None, None, spk, seed, keys)) for p in (params, other))
    assert np.abs(a - b)[:, n_seed:].max() > 1e-3 and np.array_equal(a[:, :n_seed], b[:, :n_seed])


def test_sampler_reveals_in_order_of_rank(tiny):
    """With a model that ignores its context, each token is a function of its own draws: changing the draws
    of the slot of one round changes exactly the tokens that round reveals."""
    task, params, low, spk, seed = tiny
    scfg = SamplerConfig(num_iter=4, diffusion_steps="3")
    draws = jax.tree.map(np.asarray, window_draws(task, scfg, 2, jax.random.split(jax.random.key(3), 2)))
    run = jax.jit(lambda d: sample_with_draws(task, scfg, 2, params, low, None, None, spk, seed, d))
    base = np.asarray(run(draws))
    counts, k = reveal_slots(scfg, 14)
    r = 1  # perturb round 1's x_T; tokens revealed before round 1 (rounds 0) and seeds must not move
    changed = dict(draws, x_T=draws["x_T"].copy())
    changed["x_T"][r] += 1.0
    moved = np.abs(np.asarray(run(changed)) - base).sum(-1) > 1e-6  # [B, L]
    orders = draws["orders"]
    for row in range(2):
        revealed_r = set(orders[row, counts[r + 1]:counts[r]].tolist())
        earlier = set(orders[row, counts[1]:counts[0]].tolist()) | {0, 1}
        assert revealed_r <= set(np.flatnonzero(moved[row]).tolist())  # this round's tokens changed
        assert not any(moved[row, list(earlier)])  # earlier rounds' and the seeds did not


def test_phases_cover_the_rounds_and_cut_the_padded_work():
    """Consecutive runs of rounds, each with a slab that holds what its rounds reveal and an encoder width
    that holds what they see; at paper size the split does less work than one slab for every round."""
    import dataclasses

    from magjax.generation.sampling import sampler_phases
    from magjax.models.configs import MMAGConfig as Paper

    paper = types.SimpleNamespace(cfg=Paper(), **_DIFFUSION)
    for scfg in (SamplerConfig(), SamplerConfig(num_iter=8), SamplerConfig(num_iter=3, phases=8), SamplerConfig(phases=1)):
        l, n_seed = paper.cfg.length, 4
        phases = sampler_phases(paper, scfg, l, n_seed)
        assert 1 <= len(phases) <= min(scfg.phases or 4, scfg.num_iter)
        assert [p.start for p in phases] == [0] + [p.stop for p in phases[:-1]] and phases[-1].stop == scfg.num_iter
        counts, k = reveal_slots(scfg, l - n_seed)
        for p in phases:
            for s in range(p.start, p.stop):
                assert counts[s] - counts[s + 1] <= p.slots <= k and l - counts[s] <= p.seen <= l
        if scfg.phases == 1:
            assert phases == (type(phases[0])(0, scfg.num_iter, k, l - counts[scfg.num_iter - 1]),)
    # the split is the cheapest of all splits into at most 4 runs (exhaustive, in Python integers)
    import itertools

    counts, _ = reveal_slots(SamplerConfig(), 60)
    rev, seen = [max(int(a - b), 1) for a, b in zip(counts[:-1], counts[1:], strict=True)], [max(64 - int(c), 1) for c in counts[:-1]]
    cfg, head = paper.cfg, paper.cfg.diffloss
    enc, slot = cfg.enc_depth * 12 * cfg.width ** 2, 50 * (5 * head.depth + 2) * head.width ** 2
    cost = lambda runs: sum((b - a) * (enc * (cfg.buffer + max(seen[a:b])) + slot * max(rev[a:b])) for a, b in runs)
    splits = [list(zip((0, *cut), (*cut, 16), strict=True)) for n in range(4) for cut in itertools.combinations(range(1, 16), n)]
    phases = sampler_phases(paper, SamplerConfig(phases=4), 64, 4)
    assert cost([(p.start, p.stop) for p in phases]) == min(map(cost, splits))
    assert sampler_phases(paper, SamplerConfig(), 64, 4) == phases  # at paper size every phase pays for its compile
    tiny = types.SimpleNamespace(cfg=dataclasses.replace(Paper(), width=16, enc_depth=1, diffloss=DiffLossConfig(width=16, depth=1)),
                                 **_DIFFUSION)
    assert len(sampler_phases(tiny, SamplerConfig(), 64, 4)) == 1 < len(sampler_phases(tiny, SamplerConfig(phases=4), 64, 4))
    _, k = reveal_slots(SamplerConfig(), 60)
    assert sum((p.stop - p.start) * p.slots for p in phases) < 0.8 * 16 * k  # the slab's empty slots mostly gone
    with pytest.raises(ValueError, match="phases must be >= 1"):
        SamplerConfig(phases=0)


@pytest.mark.parametrize("window", [0, 3])
def test_encoder_over_the_visible_tokens_equals_the_masked_one(tiny, window):
    """``MMAG(..., encode=positions)``: the encoder over the buffer and the given positions only gives the z
    of the encoder over all L with the hidden tokens masked, local attention included."""
    import dataclasses

    task, params, low, spk, seed = tiny
    model = MMAG(dataclasses.replace(task.cfg, attn_window=window))
    orders = np.asarray(masking.random_orders(jax.random.key(4), 2, 16, 3))
    ranks = np.asarray(masking.ranks(orders))
    hidden = ranks < 9  # ranks 9.. visible: 7 tokens, the 3 seeds among them
    cond = model.apply({"params": params}, low, None, None, method=MMAG.condition)
    drop = np.asarray([False, True])
    full = model.apply({"params": params}, seed, hidden, cond, spk, drop)
    for seen in (7, 10):  # exactly the visible ones, and three hidden ones besides
        part = model.apply({"params": params}, seed, hidden, cond, spk, drop, orders[:, 16 - seen:])
        np.testing.assert_allclose(np.asarray(part), np.asarray(full), rtol=1e-5, atol=1e-5)
    hidden_too = model.apply({"params": params}, seed, np.zeros_like(hidden), cond, spk, drop, orders[:, 16 - 10:])
    assert np.abs(np.asarray(hidden_too) - np.asarray(full)).max() > 1e-3  # the check sees a token that should be masked


@pytest.mark.parametrize("scfg", [SamplerConfig(num_iter=6, diffusion_steps="10", phases=4),
                                  SamplerConfig(num_iter=5, diffusion_steps="ddim8", method="ddim", cfg=2.0, phases=3)])
def test_phased_sampler_equals_one_slab_for_every_round(tiny, scfg):
    """The rounds in phases (their own slab and encoder width) give the tokens of one slab and a full
    encoder for every round, on the same draws."""
    import dataclasses

    from magjax.generation.sampling import sampler_phases

    task, params, low, spk, seed = tiny
    draws = window_draws(task, scfg, 3, jax.random.split(jax.random.key(5), 2))
    run = lambda c: np.asarray(jax.jit(lambda p: sample_with_draws(task, c, 3, p, low, None, None, spk, seed, draws))(params))
    one = dataclasses.replace(scfg, phases=1)
    assert len(sampler_phases(task, scfg, 16, 3)) > 1 and len(sampler_phases(task, one, 16, 3)) == 1
    np.testing.assert_allclose(run(scfg), run(one), rtol=1e-4, atol=1e-4)  # composite: 6 rounds of chains


def test_hinted_sampler_keeps_known_tokens_anywhere(tiny):
    """Known tokens anywhere in the window (gesture hints) come back exactly and every other token is
    revealed; one compiled program serves every known set; with only the seed known it gives the plain
    sampler's tokens; a row gets the same tokens alone or batched with a row of another known set."""
    task, params, low, spk, seed = tiny
    scfg, n_seed = SamplerConfig(num_iter=4, diffusion_steps="5"), 3
    keys = jax.random.split(jax.random.key(5), 2)
    hinted = make_window_sampler(task, scfg, n_seed, hinted=True)
    plain = make_window_sampler(task, scfg, n_seed)
    programs = hinted._cache_size()  # shared in the process: count the programs this test adds
    first = np.broadcast_to(np.arange(16) < n_seed, (2, 16))
    np.testing.assert_allclose(np.asarray(hinted(params, low, None, None, spk, seed, keys, first)),
                               np.asarray(plain(params, low, None, None, spk, seed, keys)), rtol=1e-5, atol=1e-5)
    known = first.copy()
    known[0, 7:10] = True  # a stretch in the middle
    known[1, [5, 11, 15]] = True  # key poses, one on the last token
    out = np.asarray(hinted(params, low, None, None, spk, seed, keys, known))
    np.testing.assert_array_equal(out[known], seed[known])
    assert np.all(np.abs(out[~known] - seed[~known]).sum(-1) > 1e-3) and np.all(np.isfinite(out))
    everything = np.ones((2, 16), bool)
    np.testing.assert_array_equal(np.asarray(hinted(params, low, None, None, spk, seed, keys, everything)), seed)
    assert hinted._cache_size() - programs <= 1  # the known set is data, not a shape
    for row in range(2):
        alone = hinted(params, low[row: row + 1], None, None, spk[row: row + 1], seed[row: row + 1], keys[row: row + 1],
                       known[row: row + 1])
        np.testing.assert_allclose(np.asarray(alone)[0], out[row], rtol=1e-5, atol=1e-5)
    draws = window_draws(task, scfg, n_seed, keys, known)
    ranks = np.asarray(masking.ranks(draws["orders"]))
    assert all(ranks[r][known[r]].min() > ranks[r][~known[r]].max() for r in range(2))  # known tokens rank last


def test_hinted_sampler_writes_given_channels_back(tiny):
    """Part hints without training: the given channels of hidden tokens come back exactly, the others are
    sampled (and differ from a run without the hint), the known tokens stay as they came."""
    task, params, low, spk, seed = tiny
    scfg, n_seed = SamplerConfig(num_iter=3, diffusion_steps="4"), 2
    keys = jax.random.split(jax.random.key(9), 2)
    hinted = make_window_sampler(task, scfg, n_seed, hinted=True)
    known = np.broadcast_to(np.arange(16) < n_seed, (2, 16)).copy()
    channels = np.zeros((2, 16, 4), bool)
    channels[:, n_seed:, 1:3] = True  # two of the four channels of every free token
    out = np.asarray(hinted(params, low, None, None, spk, seed, keys, known, channels))
    np.testing.assert_array_equal(out[channels], seed[channels])
    np.testing.assert_array_equal(out[:, :n_seed], seed[:, :n_seed])
    free = out[:, n_seed:][..., [0, 3]]
    plain = np.asarray(hinted(params, low, None, None, spk, seed, keys, known))[:, n_seed:][..., [0, 3]]
    assert np.all(np.isfinite(free)) and np.abs(free - plain).max() > 1e-4  # the free channels follow the given ones
