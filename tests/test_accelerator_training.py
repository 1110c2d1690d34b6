"""Training options for accelerators, checked on CPU: gradient accumulation, sharded (FSDP) state,
device prefetch, bf16 compute."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from magjax.models.configs import DiffLossConfig, FusionConfig, MMAGConfig, MTAVAEConfig, VAEConfig
from magjax.train.configs import MMAGTrainConfig
from magjax.train.mmag_task import MMAGTask
from magjax.train.state import TrainState, make_step, split_micro
from magjax.train.vae_task import MTAVAETask


def tiny_mmag(**cfg):
    vae = MTAVAETask(MTAVAEConfig(vae=VAEConfig(width=16, layers=1, latent_dim=4), parts=("lower",), align_audio=False,
                                  align_text=False))
    mcfg = MMAGConfig(token_dim=4, length=16, width=32, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=3,
                      fusion=FusionConfig(width=16, low_dim=5, text=True, vocab_size=11, text_dim=8, heads=2, hubert_dim=12),
                      diffloss=DiffLossConfig(width=16, depth=1), **cfg)
    rng = np.random.default_rng(0)
    b = 8
    batch = {"lower": rng.normal(size=(b, 16, 61)).astype(np.float32), "mfcc": rng.normal(size=(b, 16, 3)).astype(np.float32),
             "onset_amp": rng.normal(size=(b, 16, 2)).astype(np.float32), "hubert": rng.normal(size=(b, 16, 12)).astype(np.float32),
             "word_ids": rng.integers(0, 11, size=(b, 16)).astype(np.int32), "speaker": rng.integers(0, 3, size=b).astype(np.int32)}
    vae_params = vae.init_params(jax.random.key(0), batch)
    task = MMAGTask(mcfg, MMAGTrainConfig(diffusion_mul=2, text_drop=0.3), vae, vae_params, latent_scale=1.0)
    return task, jax.jit(task.init_params)(jax.random.key(1), batch), batch


def _assert_same_gradients(p0, p1, p2):
    """SGD(1) steps from p0: p0 - p1 and p0 - p2 are the two gradients. Per leaf, to 1e-4 of the leaf's
    largest gradient (the composite rule): summing K partial gradients adds in another order, and a
    gradient through arccos (the geodesic loss) or a softmax keeps ~1e-6 of that noise."""
    for a, b, c in zip(jax.tree.leaves(p0), jax.tree.leaves(p1), jax.tree.leaves(p2), strict=True):
        g1, g2 = np.asarray(a) - np.asarray(b), np.asarray(a) - np.asarray(c)
        np.testing.assert_allclose(g2, g1, rtol=0, atol=1e-4 * max(np.abs(g1).max(), 1e-8))


@pytest.fixture(scope="module")
def mmag():
    return tiny_mmag()


def test_micro_batches_are_strided_rows_with_their_draws():
    x = np.arange(8 * 3).reshape(24)  # 8 rows, 3 entries per row, row-major
    m = np.asarray(split_micro(jnp.asarray(x), 8, 2))
    assert m.shape == (2, 12)
    np.testing.assert_array_equal(m[0], np.concatenate([x[3 * r: 3 * r + 3] for r in (0, 2, 4, 6)]))
    np.testing.assert_array_equal(m[1], np.concatenate([x[3 * r: 3 * r + 3] for r in (1, 3, 5, 7)]))


@pytest.mark.slow
def test_grad_accumulation_equals_the_whole_batch(mmag, k=4):
    """One SGD step (the update is -grad, so params compare gradients) from K micro-batches equals the
    one-batch step: loss, gradient and metrics. The micro-batches hide different numbers of tokens, so an
    unweighted mean of their losses would differ (checked: the test can see a wrong weighting)."""
    task, params, batch = mmag
    tx = optax.sgd(1.0)
    state = TrainState.create(params, tx)
    key = jax.random.key(3)
    whole = jax.jit(make_step(task.loss, tx, 0.5))
    accum = jax.jit(make_step(task.loss, tx, 0.5, grad_accum=k, draws=task.draws, loss_given=task.loss_given))
    s1, m1 = whole(state, task.frozen, batch, key)
    s2, m2 = accum(state, task.frozen, batch, key)
    np.testing.assert_allclose(float(m2["loss"]), float(m1["loss"]), rtol=1e-5)
    np.testing.assert_allclose(float(m2["diffusion"]), float(m1["diffusion"]), rtol=1e-5)
    np.testing.assert_allclose(float(m2["grad_norm"]), float(m1["grad_norm"]), rtol=1e-5)
    _assert_same_gradients(state.params, s1.params, s2.params)
    assert "loss_weight" not in m1 and "loss_weight" not in m2



def test_grad_accumulation_weights_micro_batches_by_the_loss_normaliser():
    """A loss normalised by a count that differs between micro-batches (a masked mean): the accumulated
    loss and gradient are the whole batch's, not the mean of the micro-batch means."""
    x = jnp.asarray(np.random.default_rng(2).normal(size=(8, 5)).astype(np.float32))
    mask = jnp.asarray(np.array([1, 1, 1, 0, 1, 0, 1, 0], np.float32))  # rows 0,2,4,6 all in; 1,3,5,7: one of four

    def loss_given(p, frozen, batch, draws):
        per_row = jnp.sum((batch["x"] * p["w"]) ** 2, axis=1)
        n = jnp.sum(draws)
        return jnp.sum(per_row * draws) / jnp.maximum(n, 1.0), {"loss_weight": n}

    loss_fn = lambda p, f, b, k: loss_given(p, f, b, mask)
    tx = optax.sgd(1.0)
    state = TrainState.create({"w": jnp.linspace(0.5, 1.5, 5)}, tx)
    s1, m1 = make_step(loss_fn, tx, 0.0)(state, None, {"x": x}, jax.random.key(0))
    accumulated = make_step(loss_fn, tx, 0.0, grad_accum=2, draws=lambda k, b: mask, loss_given=loss_given)
    s2, m2 = accumulated(state, None, {"x": x}, jax.random.key(0))
    np.testing.assert_allclose(float(m2["loss"]), float(m1["loss"]), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s2.params["w"]), np.asarray(s1.params["w"]), rtol=1e-6)
    halves = [float(loss_given(state.params, None, {"x": x[j::2]}, mask[j::2])[0]) for j in (0, 1)]
    assert abs(np.mean(halves) - float(m1["loss"])) > 0.05 * float(m1["loss"])


@pytest.fixture(scope="module")
def motion_cache(tiny_corpus, tmp_path_factory):
    from magjax.data.cache import FeatureCache
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig

    out = tmp_path_factory.mktemp("accel_cache") / "c"
    prepare(Beat2DataConfig(root=str(tiny_corpus)), PrepareConfig(features=("motion",), window=32, stride=16), str(out), progress=False)
    return FeatureCache(out)


@pytest.mark.slow
def test_fsdp_state_trains_like_the_replicated_one(motion_cache, tmp_path):
    """8 fake devices: the state split over ``data`` (each kernel holds 1/8 of its rows on a device, the
    small arrays whole) trains to the replicated run's losses and params, resumes from its own
    checkpoint, and loads back as a run; with gradient accumulation (2 micro-batches) on top."""
    from test_train import _assert_same_training, _flat
    from train_setup import small_task

    from magjax.core.checkpoint import find_checkpoints
    from magjax.train.loop import train

    assert jax.device_count() == 8
    task, optim, tcfg = small_task(steps=3)
    tcfg = dataclasses.replace(tcfg, batch_size=16)
    repl = train(task, optim, tcfg, motion_cache, str(tmp_path / "repl"), progress=False)
    fsdp_cfg = dataclasses.replace(tcfg, state_sharding="fsdp")
    part = train(task, optim, dataclasses.replace(fsdp_cfg, steps=2), motion_cache, str(tmp_path / "fsdp"), progress=False)
    assert part["step"] == 2
    fsdp = train(task, optim, fsdp_cfg, motion_cache, str(tmp_path / "fsdp"), progress=False)
    assert fsdp["source"] == "workdir step 2"
    kernel = fsdp["state"].opt_state[1][0].mu["lower_vae"]["encoder"]["main_0"]["kernel"]
    assert "data" in tuple(kernel.sharding.spec)
    assert {s.data.shape for s in kernel.addressable_shards} == {(kernel.shape[0], kernel.shape[1], kernel.shape[2] // 8)}
    bias = fsdp["state"].params["lower_vae"]["encoder"]["main_0"]["bias"]
    assert bias.sharding.is_fully_replicated
    _assert_same_training(tmp_path / "repl", tmp_path / "fsdp", _flat(repl["state"].params), _flat(fsdp["state"].params))

    accum = train(task, optim, dataclasses.replace(fsdp_cfg, grad_accum=2), motion_cache, str(tmp_path / "accum"), progress=False)
    _assert_same_training(tmp_path / "repl", tmp_path / "accum", _flat(repl["state"].params), _flat(accum["state"].params))

    ck = find_checkpoints(str(tmp_path / "fsdp"))
    try:
        params = ck.restore_params(jax.eval_shape(task.init_params, jax.random.key(0), task.example_batch()))
    finally:
        ck.close()
    for k, v in _flat(params).items():
        np.testing.assert_array_equal(v, _flat(fsdp["state"].ema_params)[k], err_msg=k)


class _Counting:
    """A host iterator with grain's get_state/set_state: batch i is {"x": [i]}."""

    def __init__(self, n):
        self.i, self.n = 0, n

    def __next__(self):
        if self.i >= self.n:
            raise StopIteration
        self.i += 1
        return {"x": np.asarray([self.i - 1])}

    def get_state(self):
        return {"i": self.i}


@pytest.mark.parametrize("depth", [0, 1, 2, 5])
def test_prefetch_keeps_order_and_the_consumed_position(depth):
    from magjax.train.prefetch import DevicePrefetch

    it = _Counting(6)
    puts = []
    feed = DevicePrefetch(it, lambda b: (puts.append(int(b["x"][0])), jax.device_put(b))[1], depth)
    got = []
    for batch, state in feed:
        got.append((int(batch["x"][0]), state["i"]))
        assert len(puts) == min(len(got) + depth, 6)  # `depth` batches already on the device
    assert got == [(i, i + 1) for i in range(6)]


@pytest.mark.slow  # four training runs; the inner loop keeps test_train's resume checks
def test_prefetch_leaves_training_unchanged(motion_cache, tmp_path):
    """Runs with prefetch 0 and 2 train bit for bit alike, and a run stopped at step 2 (with two batches
    read ahead) resumes from the consumed position: the same params as the uninterrupted run."""
    from train_setup import small_task

    from magjax.train.loop import train

    task, optim, tcfg = small_task(steps=4)
    runs = {}
    for depth in (0, 2):
        runs[depth] = train(task, optim, dataclasses.replace(tcfg, prefetch=depth), motion_cache, str(tmp_path / f"d{depth}"),
                            num_devices=1, progress=False)
    train(task, optim, dataclasses.replace(tcfg, steps=2), motion_cache, str(tmp_path / "resumed"), num_devices=1, progress=False)
    resumed = train(task, optim, tcfg, motion_cache, str(tmp_path / "resumed"), num_devices=1, progress=False)
    for other in (runs[2], resumed):
        for a, b in zip(jax.tree.leaves(runs[0]["state"].params), jax.tree.leaves(other["state"].params), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_profile_trace_and_step_costs_in_the_metrics(motion_cache, tmp_path):
    """``profile=(1, 3)`` writes a jax.profiler trace (xplane) under WORKDIR/profile; every metrics row
    has the step time, windows/s, the compiled step's FLOPs and TFLOP/s, and no MFU on a CPU."""
    from train_setup import small_task

    from magjax.train.loop import train
    from magjax.train.metrics import read_metrics

    task, optim, tcfg = small_task(steps=4)
    train(task, optim, tcfg, motion_cache, str(tmp_path / "w"), num_devices=1, progress=False, profile=(1, 3))
    traces = list((tmp_path / "w" / "profile").rglob("*.xplane.pb"))
    assert traces and traces[0].stat().st_size > 0
    rows = read_metrics(str(tmp_path / "w" / "metrics.jsonl"))
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    for r in rows:
        assert r["flops_per_step"] > 1e6 and r["step_time_s"] > 0 and r["windows_per_s"] > 0 and r["tflops_per_s"] > 0
        assert "mfu" not in r
    flops = rows[0]["flops_per_step"]
    assert rows[-1]["tflops_per_s"] == pytest.approx(flops / rows[-1]["step_time_s"] / 1e12, rel=1e-2)


def test_peak_table_matches_device_kinds_and_orders_its_rates():
    """What the lookup does, not the table's numbers again: every entry is reachable (no earlier prefix
    shadows it: an H100 PCIe is not read as the SXM part, a v5e as a v5p), the device kinds JAX reports
    match, case and precision spellings are read, and each chip's rates keep the vendors' order: bf16 at
    least the default fp32 rate, which is at least plain fp32; on NVIDIA's tensor cores TF32 is half bf16."""
    from magjax.train.accelerators import PEAKS, peak_flops

    for prefix, rates in PEAKS:
        assert peak_flops(prefix.upper() + " 80GB", "bfloat16") == rates[0], prefix  # its own row, not an earlier one
        bf16, fp32, highest = rates
        assert bf16 >= fp32 >= highest > 0, prefix
        if prefix.startswith("nvidia"):
            assert fp32 == pytest.approx(bf16 / 2, rel=0.01), prefix
        if prefix.startswith("tpu"):
            assert fp32 == bf16, prefix  # a float32 matmul at default precision is one bf16 pass
    sxm, pcie = peak_flops("NVIDIA H100 80GB HBM3", "bfloat16"), peak_flops("NVIDIA H100 PCIe", "bfloat16")
    assert pcie < sxm and peak_flops("TPU v5 lite", "bfloat16") < peak_flops("TPU v5p", "bfloat16")
    assert peak_flops("NVIDIA H100 80GB HBM3", "float32", "HIGHEST") == peak_flops("nvidia h100", "float32", "float32")
    assert peak_flops("NVIDIA H100 80GB HBM3", "float32", "highest") < peak_flops("NVIDIA H100 80GB HBM3", "float32")
    assert peak_flops("NVIDIA H100 80GB HBM3", "float32", None) == peak_flops("NVIDIA H100 80GB HBM3", "float32", "default")
    for kind in ("cpu", "TFRT_CPU_0", "AMD Instinct MI300X", ""):
        assert peak_flops(kind, "float32") is None and peak_flops(kind, "bfloat16") is None


def test_mfu_is_the_steps_flops_over_the_devices_peak():
    from magjax.train.loop import StepPerformance

    row = StepPerformance(flops=2e12, devices=4, device_kind="NVIDIA H100 80GB HBM3", peak=1e15).row(0.01)
    assert row["flops_per_step"] == 8e12 and row["tflops_per_s"] == 800.0 and row["mfu"] == 0.2
    assert "mfu" not in StepPerformance(2e12, 4, "cpu", None).row(0.01)  # no peak known, no MFU


def _products(jaxpr, out=None):
    """Counter of (primitive, lhs dtype, rhs dtype) of every matmul / convolution in a jaxpr, sub-jaxprs included."""
    import collections

    out = collections.Counter() if out is None else out
    for e in jaxpr.eqns:
        if e.primitive.name in ("dot_general", "conv_general_dilated"):
            out[(e.primitive.name, str(e.invars[0].aval.dtype), str(e.invars[1].aval.dtype))] += 1
        for v in e.params.values():
            sub = getattr(v, "jaxpr", None)
            if sub is not None:
                _products(getattr(sub, "jaxpr", sub), out)
    return out


def _perturbed(params, scale=0.1):
    """Params off their init (the head's zero-initialised output layer would make both losses identical)."""
    rng = np.random.default_rng(0)
    return jax.tree.map(lambda x: x + scale * rng.normal(size=x.shape).astype(np.float32), params)


BF16_REL = 1e-2  # bf16 keeps 8 mantissa bits (rounding 2^-9 = 2e-3 per product); ~10 layers of it compound to ~1e-2 at worst


@pytest.mark.slow
def test_bf16_mmag_computes_in_bf16_and_its_loss_is_close(mmag):
    """``compute_dtype=bfloat16``: every product of the trained model (forward and backward) is bf16; the
    only float32 products are the frozen stage-1 encoder's (the token targets); loss and gradient within
    ``BF16_REL`` of float32; params stay float32."""
    task, params, batch = mmag
    params = _perturbed(params)
    t16 = task.with_compute_dtype(jnp.bfloat16)
    key = jax.random.key(3)
    grads = lambda t: jax.jit(jax.value_and_grad(lambda p: t.loss(p, t.frozen, batch, key)[0]))(params)
    (l32, g32), (l16, g16) = grads(task), grads(t16)
    assert abs(float(l16) - float(l32)) <= BF16_REL * abs(float(l32))
    assert float(l16) != float(l32)  # it did compute in bf16
    import optax

    assert float(optax.tree.norm(jax.tree.map(lambda a, b: a - b, g16, g32))) <= 2 * BF16_REL * float(optax.tree.norm(g32))
    assert all(g.dtype == jnp.float32 for g in jax.tree.leaves(g16))
    prods = _products(jax.make_jaxpr(lambda p: jax.value_and_grad(lambda q: t16.loss(q, t16.frozen, batch, key)[0])(p))(params).jaxpr)
    frozen = _products(jax.make_jaxpr(lambda: task.latents(task.frozen["vae"], batch, task.frozen["norm"]))().jaxpr)
    fp32 = {k: v for k, v in prods.items() if "float32" in k}
    assert fp32 == dict(frozen)
    assert prods[("dot_general", "bfloat16", "bfloat16")] > 50
    fp32_model = _products(jax.make_jaxpr(lambda p: jax.grad(lambda q: task.loss(q, task.frozen, batch, key)[0])(p))(params).jaxpr)
    assert not any("bfloat16" in k for k in fp32_model)  # and the float32 model has no bf16 product at all


def test_bf16_vae_loss_is_close_and_a_bf16_run_learns(motion_cache, tmp_path):
    """The part VAEs' convolutions in bf16: loss within ``BF16_REL`` of float32; a bf16 tiny run's loss falls
    like the float32 run's (same steps, same data)."""
    from train_setup import small_task

    from magjax.train.loop import train
    from magjax.train.metrics import read_metrics

    task, optim, tcfg = small_task(steps=30)
    batch = {"lower": np.asarray(np.random.default_rng(4).normal(size=(4, 32, 61)), np.float32)}
    params = _perturbed(jax.jit(task.init_params)(jax.random.key(0), batch), 0.02)
    t16 = task.with_compute_dtype(jnp.bfloat16)
    l32 = float(jax.jit(task.loss)(params, None, batch, jax.random.key(1))[0])
    l16 = float(jax.jit(t16.loss)(params, None, batch, jax.random.key(1))[0])
    assert abs(l16 - l32) <= BF16_REL * abs(l32) and l16 != l32
    jaxpr = jax.make_jaxpr(lambda p: t16.loss(p, None, batch, jax.random.key(1)))(params).jaxpr
    assert ("conv_general_dilated", "bfloat16", "bfloat16") in _products(jaxpr)

    tcfg = dataclasses.replace(tcfg, ckpt_every=30, eval_every=0)
    finals = {}
    for dt in ("float32", "bfloat16"):
        train(task, optim, dataclasses.replace(tcfg, compute_dtype=dt), motion_cache, str(tmp_path / dt), num_devices=1, progress=False)
        rows = read_metrics(str(tmp_path / dt / "metrics.jsonl"))
        first, last = rows[0]["loss"], np.mean([r["loss"] for r in rows[-5:]])
        assert last < 0.8 * first, (dt, first, last)
        finals[dt] = last
    assert finals["bfloat16"] <= 1.1 * finals["float32"]


def test_train_cli_checks_its_accelerator_flags(tmp_path, capsys):
    """The multi-host flags come as a set; --profile takes STEP_A:STEP_B; a bad compute dtype is named."""
    from magjax.cli import main

    base = ["train", "vae", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data", str(tmp_path / "none"), "--workdir",
            str(tmp_path / "w")]
    assert main(base + ["--coordinator", "10.0.0.1:1234"]) == 2
    assert "need all of --coordinator HOST:PORT, --num-processes N and --process-id I" in capsys.readouterr().err
    assert main(base + ["--coordinator", "10.0.0.1:1234", "--num-processes", "2", "--process-id", "2"]) == 2
    assert "--process-id 2 is outside 0..1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(base + ["--profile", "5:3"])
    assert e.value.code == 2 and "0 <= STEP_A < STEP_B" in capsys.readouterr().err
    assert main(base + ["--config.train.compute_dtype=float16"]) == 2
    assert "compute_dtype must be 'float32' or 'bfloat16'" in capsys.readouterr().err
