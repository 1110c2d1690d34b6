"""The training loop every stage runs: mesh, data, init, resume, jitted steps, eval, checkpoints, logs.

A *task* supplies what differs between stages::

    name: str                                  # recorded in checkpoints; a stage refuses another's
    fields: tuple[str, ...]                    # features the loader reads
    frozen                                     # pytree of non-trained inputs (None when there are none)
    init_params(key, batch) -> params
    loss(params, frozen, batch, key) -> (loss, metrics)   # pure; all randomness from key
    draws(key, batch) -> draws                 # the step's randomness; leaves lead with the batch rows
    loss_given(params, frozen, batch, draws) -> (loss, metrics)   # loss == loss_given(.., draws(key, batch))
    example_batch() -> batch                   # zeros shaped like one batch (init's shapes)
    with_compute_dtype(dtype) -> task          # the same task computing in dtype (params stay float32)

``draws`` / ``loss_given`` let gradient accumulation (``train.grad_accum``) draw once and split.

Resume order: the workdir's own latest checkpoint, else ``resume`` (another run's full state and data
position), else ``init_from`` (params only), else scratch. SIGINT/SIGTERM save a checkpoint and stop.
A non-finite loss stops the run, naming the step and the last good checkpoint.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import threading
import time
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from magjax.core.errors import MagjaxError, ModelFileError
from magjax.data.cache import FeatureCache
from magjax.data.loader import train_batches
from magjax.train.accelerators import device_peak
from magjax.train.checkpoint import Checkpoints, find_checkpoints
from magjax.train.configs import OptimConfig, TrainConfig
from magjax.train.metrics import MetricsWriter, to_floats
from magjax.train.optim import make_optimizer
from magjax.train.prefetch import DevicePrefetch
from magjax.train.sharding import batch_sharded, global_batch, make_mesh, micro_sharded, replicated, state_shardings
from magjax.train.state import LOSS_WEIGHT, TrainState, make_step

log = logging.getLogger(__name__)


class TrainingError(MagjaxError):
    """A run that cannot continue (non-finite loss, wrong checkpoint kind)."""


class Task(Protocol):
    name: str
    fields: tuple[str, ...]
    frozen: Any

    def init_params(self, key, batch) -> Any: ...

    def loss(self, params, frozen, batch, key) -> tuple[jax.Array, dict]: ...

    def draws(self, key, batch) -> Any: ...

    def loss_given(self, params, frozen, batch, draws) -> tuple[jax.Array, dict]: ...

    def example_batch(self) -> dict: ...

    def with_compute_dtype(self, dtype) -> "Task": ...


def _stop_signals():
    flag = {"stop": None}

    def handler(signum, _frame):
        flag["stop"] = signal.Signals(signum).name

    if threading.current_thread() is not threading.main_thread():
        return flag, {}  # signal handlers can only be installed from the main thread
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    return flag, previous


@dataclasses.dataclass(frozen=True)
class StepPerformance:
    """What one compiled step costs: ``flops`` per device (XLA's cost analysis), the device count, and
    the peak FLOP/s of one device (None when unknown: CPUs, unlisted accelerators)."""

    flops: float
    devices: int
    device_kind: str
    peak: float | None

    def row(self, step_s: float) -> dict:
        """The metrics.jsonl fields of a step that took ``step_s`` seconds."""
        out = {"step_time_s": round(step_s, 6), "flops_per_step": float(f"{self.flops * self.devices:.4g}"),
               "tflops_per_s": float(f"{self.flops * self.devices / step_s / 1e12:.4g}")}
        if self.peak and self.flops:
            out["mfu"] = float(f"{self.flops / step_s / self.peak:.4g}")
        return out


def step_performance(compiled, mesh, compute_dtype: str) -> StepPerformance:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    kind, peak = device_peak(compute_dtype)
    return StepPerformance(float((cost or {}).get("flops", 0.0)), mesh.size, kind, peak)


def jit_step(task: Task, tx, ema_decay: float, tcfg: TrainConfig, mesh, state_sh):
    """The jitted train step ``(state, frozen, batch, base_key) -> (state, metrics)`` the loop runs: batch
    on ``data``, the state in ``state_sh`` (``state_shardings``; FSDP gathers the params for the passes),
    ``tcfg.grad_accum`` micro-batches per update, the state donated."""
    repl = replicated(mesh)
    step = make_step(task.loss, tx, ema_decay, grad_accum=tcfg.grad_accum, draws=task.draws, loss_given=task.loss_given,
                     micro_sharding=micro_sharded(mesh), compute_sharding=repl if tcfg.state_sharding == "fsdp" else None)
    return jax.jit(step, in_shardings=(state_sh, repl, batch_sharded(mesh), repl), out_shardings=(state_sh, repl),
                   donate_argnums=(0,))


def train(task: Task, optim: OptimConfig, tcfg: TrainConfig, cache: FeatureCache | str, workdir: str, *,
          config_json: dict | None = None, resume: str | None = None, init_from: str | None = None,
          num_devices: int | None = None, progress: bool = True, tensorboard: bool = False,
          profile: tuple[int, int] | None = None) -> dict:
    """Run (or continue) a training run in ``workdir``; returns a summary.

    ``profile=(a, b)``: a ``jax.profiler`` trace of steps ``a + 1 .. b`` written to ``workdir/profile``
    (TensorBoard's profile plugin or Perfetto read it). Every logged row of ``metrics.jsonl`` has the
    step time, windows/s, the step's FLOPs (XLA's cost analysis of the compiled step, over all devices)
    and the achieved TFLOP/s; on an accelerator of known peak (``magjax.train.accelerators``) also
    ``mfu``, the fraction of the devices' peak.
    """

    cache = FeatureCache(cache) if isinstance(cache, str) else cache
    if tcfg.compute_dtype != "float32":
        task = task.with_compute_dtype(jnp.dtype(tcfg.compute_dtype))
    os.makedirs(workdir, exist_ok=True)
    mesh = make_mesh(num_devices)
    if tcfg.grad_accum < 1 or tcfg.batch_size % (tcfg.grad_accum * mesh.size):
        raise MagjaxError(f"batch size {tcfg.batch_size} is not divisible by grad_accum {tcfg.grad_accum} x the "
                          f"{mesh.size} devices of the mesh; set --config.train.batch_size to a multiple of "
                          f"{max(tcfg.grad_accum, 1) * mesh.size}")
    repl, data = replicated(mesh), batch_sharded(mesh)
    tx = make_optimizer(optim)
    batches = lambda: train_batches(cache, "train", task.fields, tcfg.batch_size, seed=tcfg.seed)
    it = batches()
    sample = next(batches())  # a probe iterator: shapes for init, the real one stays at its start
    base_key = jax.random.key(tcfg.seed)
    init_key = jax.random.fold_in(base_key, 2**31 - 1)
    create = lambda k, b: TrainState.create(task.init_params(k, b), tx)
    shapes = jax.eval_shape(create, init_key, sample)
    state_sh = state_shardings(mesh, shapes, tcfg.state_sharding)  # replicated, or split over data (FSDP)
    # init and the optimiser state in one program; a run restored from a checkpoint compiles neither
    init_state = jax.jit(create, out_shardings=state_sh)
    # what a checkpoint restores into, from shapes alone (the trace is the one init_state then runs)
    target = jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), shapes, state_sh)

    ckpt = Checkpoints(os.path.join(workdir, "checkpoints"), keep=tcfg.keep)
    source = "scratch"

    def restore_from(ck: Checkpoints):
        meta = ck.read_meta()
        if meta.get("task") != task.name:
            raise ModelFileError(f"{ck.directory}: a {meta.get('task')!r} checkpoint, but this run trains {task.name!r}")
        return ck.restore(target)

    if ckpt.latest_step() is not None:
        state, meta = restore_from(ckpt)
        it.set_state(meta["data_state"])
        source = f"workdir step {int(state.step)}"
    elif resume:
        other = find_checkpoints(resume)
        state, meta = restore_from(other)
        it.set_state(meta["data_state"])
        source = f"resume {resume} step {int(state.step)}"
    elif init_from:
        other = find_checkpoints(init_from)
        loaded, _ = restore_from(other)
        state = jax.jit(lambda p: TrainState.create(p, tx), out_shardings=state_sh)(loaded.params)
        source = f"init-from {init_from}"
    else:
        state = init_state(init_key, sample)
    log.info("starting from %s", source)

    step_fn = jit_step(task, tx, optim.ema_decay, tcfg, mesh, state_sh)
    eval_fn = jax.jit(task.loss, in_shardings=(state_sh.ema_params, repl, data, repl), out_shardings=(repl, repl))
    # replicated on the mesh; via jit so that it also works when the mesh spans several processes
    frozen = None if task.frozen is None else jax.jit(lambda f: f, out_shardings=repl)(task.frozen)
    base_key = jax.jit(lambda: jax.random.key(tcfg.seed), out_shardings=repl)()  # global (multi-process) array
    writer = MetricsWriter(os.path.join(workdir, "metrics.jsonl"), os.path.join(workdir, "tensorboard") if tensorboard else None)
    meta_base = {"task": task.name, "config": config_json or {}, "cache": os.path.abspath(cache.path)}

    # batches read and transferred ahead of the step (two deep); each carries the data position after it
    feed = DevicePrefetch(it, lambda local: global_batch(local, mesh), tcfg.prefetch)
    data_state = it.get_state()

    def save(step):
        ckpt.save(step, state, dict(meta_base, step=step, data_state=data_state))

    step = int(state.step)
    if profile is not None and not 0 <= profile[0] < profile[1]:
        raise MagjaxError(f"--profile {profile[0]}:{profile[1]}: give STEP_A:STEP_B with 0 <= STEP_A < STEP_B")
    batch, perf = None, None
    if step < tcfg.steps:
        batch, data_state = next(feed)
        step_fn = step_fn.lower(state, frozen, batch, base_key).compile()  # once, ahead: its cost analysis
        perf = step_performance(step_fn, mesh, tcfg.compute_dtype)
    tracing = False
    flag, previous = _stop_signals()
    bar = tqdm(total=tcfg.steps, initial=step, disable=not progress or jax.process_index() != 0, unit="step")
    last_t, last_step, last = time.perf_counter(), step, {}
    try:
        while step < tcfg.steps:
            if batch is None:
                batch, data_state = next(feed)
            if profile is not None and step == profile[0] and not tracing:
                jax.profiler.start_trace(os.path.join(workdir, "profile"))
                tracing = True
            state, metrics = step_fn(state, frozen, batch, base_key)
            batch = None
            step += 1
            if tracing and step >= profile[1]:
                jax.block_until_ready(metrics)
                jax.profiler.stop_trace()
                tracing = False
                log.info("profile of steps %d-%d written to %s", profile[0] + 1, step, os.path.join(workdir, "profile"))
            if step % tcfg.log_every == 0 or step == tcfg.steps:
                last = to_floats(metrics)
                if not np.isfinite(last["loss"]):
                    good = ckpt.latest_step()
                    raise TrainingError(f"non-finite loss ({last['loss']}) at step {step}; last good checkpoint: "
                                        f"{os.path.join(ckpt.directory, str(good)) if good is not None else 'none'}")
                now = time.perf_counter()
                step_s = max(now - last_t, 1e-9) / (step - last_step)
                rate = tcfg.batch_size / step_s
                last_t, last_step = now, step
                writer.write(step, last, windows_per_s=round(rate, 2), **perf.row(step_s))
                bar.set_postfix(loss=f"{last['loss']:.4f}", win_s=f"{rate:.0f}")
            if tcfg.eval_every and step % tcfg.eval_every == 0 and "val" in cache.splits:
                writer.write(step, evaluate(eval_fn, state.ema_params, frozen, cache, task, tcfg, mesh, base_key))
            if step % tcfg.ckpt_every == 0 or step == tcfg.steps:
                save(step)
            bar.update(1)
            if flag["stop"]:
                if ckpt.latest_step() != step:
                    save(step)
                log.warning("%s: saved step %d and stopped", flag["stop"], step)
                break
    finally:
        if tracing:
            jax.profiler.stop_trace()
        bar.close()
        for s, h in previous.items():
            signal.signal(s, h)
        ckpt.close()
    return {"step": step, "source": source, "last_metrics": last, "stopped_by": flag["stop"], "state": state}


def evaluate(eval_fn, params, frozen, cache, task, tcfg, mesh, key) -> dict:
    """Mean loss terms over the first ``eval_batches`` validation batches (fixed order, fixed key)."""
    try:
        it = train_batches(cache, "val", task.fields, tcfg.batch_size, shuffle=False, num_epochs=1)
    except MagjaxError:
        return {}
    sums, n = {}, 0
    for _ in range(tcfg.eval_batches):
        try:
            local = next(it)
        except StopIteration:
            break
        _, m = eval_fn(params, frozen, global_batch(local, mesh), key)
        for k, v in to_floats({k: v for k, v in m.items() if k != LOSS_WEIGHT}).items():
            sums[k] = sums.get(k, 0.0) + v
        n += 1
    return {f"val/{k}": v / n for k, v in sums.items()} if n else {}
