"""``train``, ``train_scaling``, ``parallel``, ``fsdp``: the MTA-VAE and MMAG train steps (magjax's jitted step
against the torch reference, eager and compiled; FLOPs and the fraction of the GEMM ceiling), the step against
batch size and window length, the data-parallel step on 8 fake CPU devices, and FSDP's per-device memory."""

from __future__ import annotations

import time

from scripts.bench.fixtures import TINY_BATCH
from scripts.bench.hardware import gemm_ceiling
from scripts.bench.timing import median_time


def _jit_step(task, tx, optim):
    """magjax's train step as the train loop runs it on one device (jit, the state donated)."""
    import jax

    from magjax.train.state import make_step

    return jax.jit(make_step(task.loss, tx, optim.ema_decay), donate_argnums=(0,))


def _jax_step(task, params, optim, batch, frozen, repeats: int):
    """(compile s, step s, model FLOPs per step from XLA's cost analysis) of magjax's jitted train step."""
    import jax

    from magjax.train.optim import make_optimizer
    from magjax.train.state import TrainState

    tx = make_optimizer(optim)
    state = jax.jit(lambda p: TrainState.create(p, tx))(params)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = _jit_step(task, tx, optim).lower(state, frozen, batch, key).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    holder = [state]

    def one():
        holder[0], m = compiled(holder[0], frozen, batch, key)
        jax.block_until_ready(m["loss"])

    one()
    return compile_s, median_time(one, repeats), float(cost.get("flops", 0.0))


def _torch_step(loss_fn, module, optim, repeats: int, compile_module: bool):
    """(compile s or 0, step s) of a torch AdamW step (magjax.torch_ref.parity's trainer) on ``loss_fn(module)``."""
    import torch

    from magjax.torch_ref.parity import TorchTrainer

    trainer = TorchTrainer(module, optim)
    fn = torch.compile(module) if compile_module else module
    t0 = time.perf_counter()
    trainer.step(0, lambda: loss_fn(fn))
    first = time.perf_counter() - t0
    t = median_time(lambda: trainer.step(1, lambda: loss_fn(fn)), repeats)
    return (first - t if compile_module else 0.0), t


def bench_train(quick: bool) -> list[dict]:
    """Train steps of MTA-VAE and MMAG at the paper-size configs, small batch: magjax's jitted step vs the
    torch reference (eager; torch.compile where it works), with achieved FLOP/s against the GEMM ceiling."""

    from scripts.bench import models as bench_models

    size = "tiny" if quick else "paper"
    batch_size = TINY_BATCH if quick else 8
    repeats = 2 if quick else 5
    ceiling = gemm_ceiling(512 if quick else 2048)
    rows = [{"benchmark": "fp32 GEMM ceiling (best of jnp / numpy matmul)", "size": "512^3" if quick else "2048^3",
             "value": round(ceiling, 1), "unit": "GFLOP/s"}]
    vtask, vparams, voptim = bench_models.stage1(size)
    mtask, mparams, moptim = bench_models.stage2(size, vtask, vparams)
    vb = bench_models.vae_batch(vtask, batch_size)
    mb = bench_models.mmag_batch(mtask, batch_size)
    setups = {"MTA-VAE": (vtask, vparams, voptim, vb, None), "MMAG": (mtask, mparams, moptim, mb, mtask.frozen)}
    for name, (task, params, optim, batch, frozen) in setups.items():
        label = f"{name} {size} ({bench_models.param_count(params) / 1e6:.1f} M params), batch {batch_size} x {bench_models.WINDOW} frames"
        compile_s, t, flops = _jax_step(task, params, optim, batch, frozen, repeats)
        rows.append({"benchmark": f"{name} train step, magjax (jit)", "size": label, "value": round(batch_size / t, 2), "unit": "windows/s",
                     "step_ms": round(1e3 * t, 1), "compile_s": round(compile_s, 1), "gflop_per_step": round(flops / 1e9, 2),
                     "gflops": round(flops / t / 1e9, 1), "of_ceiling": round(flops / t / 1e9 / ceiling, 3)})
        try:
            import torch
        except ImportError:
            rows.append({"benchmark": f"{name} train step, torch reference", "size": label, "value": "skipped", "unit": "no torch"})
            continue
        loss_fn, module = _torch_loss(name, task, params, batch)
        for compiled in (False,) if quick else (False, True):  # --quick (CI smoke) skips torch.compile's ~30 s build
            tag = "torch.compile" if compiled else "eager"
            try:
                c_s, tt = _torch_step(loss_fn, module if not compiled else _torch_loss(name, task, params, batch)[1], optim, repeats,
                                      compiled)
            except Exception as exc:  # torch.compile needs a working C++ toolchain; say why when it does not
                rows.append({"benchmark": f"{name} train step, torch reference ({tag})", "size": label, "value": "failed",
                             "unit": f"{type(exc).__name__}: {str(exc).splitlines()[0][:100]}"})
                continue
            rows.append({"benchmark": f"{name} train step, torch reference ({tag})", "size": label, "value": round(batch_size / tt, 2),
                         "unit": "windows/s", "step_ms": round(1e3 * tt, 1), "compile_s": round(c_s, 1), "jax_speedup": round(tt / t, 2),
                         "torch_threads": torch.get_num_threads()})
    return rows


def bench_train_scaling(quick: bool) -> list[dict]:
    """magjax's train step time against batch size and window length (paper-size configs)."""
    from scripts.bench import models as bench_models

    size = "tiny" if quick else "paper"
    # (batch, window frames); --quick: the train section's shape (under a persistent compilation cache, as in the
    # test suite, the two sections then share the compiled steps)
    grid = [(TINY_BATCH, bench_models.WINDOW)] if quick else [(1, 64), (4, 64), (16, 64), (4, 32), (4, 128)]
    rows = []
    vtask, vparams, voptim = bench_models.stage1(size)
    for w in sorted({w for _, w in grid}):
        mtask, mparams, moptim = bench_models.stage2(size, vtask, vparams, window=w)
        for b in [b for b, ww in grid if ww == w]:
            for name, task, params, optim, batch, frozen in (
                    ("MTA-VAE", vtask, vparams, voptim, bench_models.vae_batch(vtask, b, w), None),
                    ("MMAG", mtask, mparams, moptim, bench_models.mmag_batch(mtask, b), mtask.frozen)):
                compile_s, t, flops = _jax_step(task, params, optim, batch, frozen, 3)
                rows.append({"benchmark": f"{name} train step (magjax jit)", "size": f"{size}, batch {b} x {w} frames",
                             "value": round(1e3 * t, 1), "unit": "ms/step", "windows_per_s": round(b / t, 2),
                             "gflops": round(flops / t / 1e9, 1), "compile_s": round(compile_s, 1)})
    return rows


def _torch_loss(name, task, params, batch):
    """(loss_fn(module) -> scalar, torch twin module) of one train step with fresh randomness per call."""
    import jax
    import numpy as np
    import torch

    from magjax.torch_ref.parity import load_twin

    tt = lambda a: torch.from_numpy(np.array(a))
    tb = {k: tt(v) for k, v in batch.items()}
    if name == "MTA-VAE":
        from magjax.torch_ref import motion_vae as tvae

        twin = load_twin(tvae.MTAVAE(task.cfg), params).train()
        kw = dict(parts=task.cfg.specs, weights=task.weights, align_audio=task.cfg.align_audio, align_text=task.cfg.align_text)
        shapes = {p: v.shape for p, v in jax.eval_shape(lambda: task.draws(jax.random.key(0),
                                                                           {p: batch[p] for p in task.cfg.parts})).items()}

        def loss_fn(m):
            noise = {p: torch.randn(s) for p, s in shapes.items()}
            return tvae.mtavae_loss(m({p: tb[p] for p in task.cfg.parts}, noise), tb, **kw)[0]

        return loss_fn, twin
    from magjax.torch_ref import mmag as tmmag
    from magjax.torch_ref import motion_vae as tvae
    from magjax.torch_ref.diffloss import TorchDiffusion

    twin = load_twin(tmmag.MMAG(task.cfg), params).train()
    vae_twin = load_twin(tvae.MTAVAE(task.vae.cfg), task.frozen["vae"])
    diffusion = TorchDiffusion(task.tcfg.diffusion_steps, learn_sigma=task.cfg.diffloss.learn_sigma)
    tb["speaker"] = tb["speaker"].long()
    if "word_ids" in tb:
        tb["word_ids"] = tb["word_ids"].long()
    b, l = batch["speaker"].shape[0], task.cfg.length
    counter = [0]

    def loss_fn(m):
        counter[0] += 1
        d = jax.tree.map(np.asarray, task.draws_of_shape(jax.random.key(counter[0]), b, l))
        d = {k: tt(v) for k, v in d.items()}
        d["t"] = d["t"].long()
        return tmmag.training_loss(m, vae_twin, diffusion, tb, d, parts=task.vae.cfg.parts, latent_scale=task.latent_scale,
                                   latent_shift=task.latent_shift, diffusion_mul=task.tcfg.diffusion_mul)

    return loss_fn, twin


def bench_parallel(quick: bool) -> list[dict]:
    """The data-parallel train step (jit + NamedSharding on a ``data`` mesh): on 8 devices (fake CPU ones
    here: ``--xla_force_host_platform_device_count=8``, set by this section) it must give the numbers of
    the 1-device step; its time is reported per device count (on one CPU the 8 fake devices share the
    same 2 cores, so this is a correctness figure, not a speed-up; GPU figures need an accelerator)."""
    import jax
    import numpy as np

    from magjax.train.configs import TrainConfig
    from magjax.train.loop import jit_step
    from magjax.train.optim import make_optimizer
    from magjax.train.sharding import batch_sharded, make_mesh, replicated, state_shardings
    from magjax.train.state import TrainState
    from scripts.bench import models as bench_models

    # tiny in both modes: 8 fake CPU devices each hold a replica of the paper-size train state (params,
    # EMA, Adam moments: ~1.1 GB) plus activations, which the 24 GB CPU machine cannot hold (killed)
    size = "tiny"
    vtask, vparams, _ = bench_models.stage1(size)
    task, params, optim = bench_models.stage2(size, vtask, vparams)
    batch = bench_models.mmag_batch(task, TINY_BATCH)
    tx = make_optimizer(optim)
    rows, finals = [], {}
    steps = 3
    for n_dev in (1, 8):
        if jax.device_count() < n_dev:
            raise SystemExit(f"parallel needs {n_dev} devices; run it as its own process (scripts/bench sets the XLA flag)")
        if n_dev == 1:  # the train section's program (its --quick batch is this one)
            state, frozen, b, key = jax.jit(lambda p: TrainState.create(p, tx))(params), task.frozen, batch, jax.random.key(0)
            step = _jit_step(task, tx, optim)
        else:  # the loop's step (jit_step): the fsdp section's replicated program is this one
            mesh = make_mesh(n_dev)
            repl, data = replicated(mesh), batch_sharded(mesh)
            state = jax.jit(lambda p: TrainState.create(p, tx), out_shardings=repl)(params)
            frozen = jax.device_put(task.frozen, repl)
            sh = state_shardings(mesh, jax.eval_shape(lambda s: s, state))
            step = jit_step(task, tx, optim.ema_decay, TrainConfig(batch_size=TINY_BATCH), mesh, sh)
            b = jax.device_put(batch, data)
            key = jax.device_put(jax.random.key(0), repl)
        t0 = time.perf_counter()
        compiled = step.lower(state, frozen, b, key).compile()
        compile_s = time.perf_counter() - t0
        losses, times = [], []
        for _ in range(steps):
            t0 = time.perf_counter()
            state, m = compiled(state, frozen, b, key)
            losses.append(float(m["loss"]))
            times.append(time.perf_counter() - t0)
        finals[n_dev] = (jax.tree.map(np.asarray, state.params), losses)
        rows.append({"benchmark": f"MMAG train step, data-parallel on {n_dev} device(s)", "size": f"{size}, global batch {TINY_BATCH}",
                     "value": round(1e3 * float(np.median(times[1:])), 1), "unit": "ms/step", "compile_s": round(compile_s, 1),
                     "devices": str(jax.devices()[0].platform)})
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree.leaves(finals[1][0]), jax.tree.leaves(finals[8][0]), strict=True))
    loss_rel = max(abs(a - b) / abs(a) for a, b in zip(finals[1][1], finals[8][1], strict=True))
    rows.append({"benchmark": f"8-device vs 1-device step: max |params diff| after {steps} steps", "size": f"{size}, lr {optim.lr}",
                 "value": float(f"{diff:.3g}"), "unit": "abs", "loss_max_rel_diff": float(f"{loss_rel:.3g}")})
    return rows


def _memory_row(compiled) -> dict:
    """Per-device bytes of a compiled SPMD program (XLA's memory analysis), in MB."""
    m = compiled.memory_analysis()
    mb = lambda b: round(b / 2**20, 1)
    peak = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
    return {"arguments_mb": mb(m.argument_size_in_bytes), "outputs_mb": mb(m.output_size_in_bytes),
            "temp_mb": mb(m.temp_size_in_bytes), "aliased_mb": mb(m.alias_size_in_bytes), "peak_mb": mb(peak)}


def bench_fsdp(quick: bool) -> list[dict]:
    """The MMAG train step on 8 fake CPU devices with the state replicated and sharded (FSDP,
    ``train.state_sharding=fsdp``): per-device memory from XLA's memory analysis of each compiled step
    (compiled from shapes alone, nothing allocated), then the FSDP step run for real. Paper size: the
    replicated state (8 copies of params, EMA and Adam moments) is what the 24 GB machine cannot hold."""
    import jax
    import numpy as np

    from magjax.train.configs import TrainConfig
    from magjax.train.loop import jit_step
    from magjax.train.optim import make_optimizer
    from magjax.train.sharding import batch_sharded, make_mesh, replicated, state_shardings
    from magjax.train.state import TrainState
    from scripts.bench import models as bench_models

    size = "tiny" if quick else "paper"
    if jax.device_count() < 8:
        raise SystemExit("fsdp needs 8 devices; run it as its own process (scripts/bench sets the XLA flag)")
    vtask, vparams, _ = bench_models.stage1(size)
    task, params, optim = bench_models.stage2(size, vtask, vparams)
    batch = bench_models.mmag_batch(task, TINY_BATCH)
    tx = make_optimizer(optim)
    mesh = make_mesh(8)
    repl, data = replicated(mesh), batch_sharded(mesh)
    create = lambda p: TrainState.create(p, tx)
    shapes = jax.eval_shape(create, params)
    frozen = jax.device_put(task.frozen, repl)
    b = jax.device_put(batch, data)
    key = jax.device_put(jax.random.key(0), repl)
    state_mb = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes)) / 2**20
    rows, compiled = [], {}
    for kind in ("replicated", "fsdp"):
        sh = state_shardings(mesh, shapes, kind)
        abstract = jax.tree.map(lambda s, d: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=d), shapes, sh)
        t0 = time.perf_counter()
        compiled[kind] = jit_step(task, tx, optim.ema_decay, TrainConfig(batch_size=TINY_BATCH, state_sharding=kind), mesh,
                                  sh).lower(abstract, frozen, b, key).compile()
        rows.append({"benchmark": f"MMAG train step per-device memory, state {kind}",
                     "size": f"{size}, 8 devices, global batch {TINY_BATCH}",
                     "value": _memory_row(compiled[kind])["peak_mb"], "unit": "MB", **_memory_row(compiled[kind]),
                     "state_mb_total": round(state_mb, 1), "compile_s": round(time.perf_counter() - t0, 1)})
    sh = state_shardings(mesh, shapes, "fsdp")
    state = jax.jit(create, out_shardings=sh)(params)
    del params
    times, losses = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        state, m = compiled["fsdp"](state, frozen, b, key)
        losses.append(float(m["loss"]))
        times.append(time.perf_counter() - t0)
    rows.append({"benchmark": "MMAG train step, FSDP state, run", "size": f"{size}, 8 devices, global batch {TINY_BATCH}",
                 "value": round(1e3 * float(np.median(times[1:])), 1), "unit": "ms/step",
                 "losses": [round(x, 4) for x in losses], "finite": bool(np.all(np.isfinite(losses)))})
    return rows
