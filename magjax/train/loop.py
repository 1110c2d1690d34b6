"""The training loop every stage runs: mesh, data, init, resume, jitted steps, eval, checkpoints, logs.

A *task* supplies what differs between stages::

    name: str                                  # recorded in checkpoints; a stage refuses another's
    fields: tuple[str | PartSpec, ...]         # features the loader reads (parts as PartSpec)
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

from magjax.core.checkpoint import Checkpoints, find_checkpoints
from magjax.core.errors import MagjaxError, ModelFileError
from magjax.core.parts import PartSpec
from magjax.data.cache import FeatureCache
from magjax.data.loader import train_batches
from magjax.train.accelerators import device_peak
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
    """What ``train`` trains: ``name`` (the kind its checkpoints record), ``fields`` (the cache arrays a batch
    holds), ``frozen`` (inputs of the step that are not trained, e.g. stage 1's params; None when there are
    none), ``init_params(key, batch)`` (the params, from a batch's shapes), ``loss(params, frozen, batch, key)
    -> (loss, metrics)`` with its randomness drawn from ``key``, ``draws(key, batch)`` (that randomness, every
    leaf leading with the batch's rows so accumulation can split it) and ``loss_given(params, frozen, batch,
    draws)`` (the loss with the randomness given: what the torch twins are fed)."""

    name: str
    fields: tuple[str | PartSpec, ...]
    frozen: Any

    def init_params(self, key, batch) -> Any:
        """The params, from a batch's shapes."""

    def loss(self, params, frozen, batch, key) -> tuple[jax.Array, dict]:
        """(loss, metrics) of ``batch``, the step's randomness drawn from ``key``."""

    def draws(self, key, batch) -> Any:
        """The step's randomness for ``batch``, every leaf leading with the batch's rows."""

    def loss_given(self, params, frozen, batch, draws) -> tuple[jax.Array, dict]:
        """(loss, metrics) with the randomness ``draws`` given (what the torch twins are fed)."""

    def example_batch(self) -> dict:
        """Zeros shaped like one training batch: what ``init_params`` needs for shapes."""

    def with_compute_dtype(self, dtype) -> Task:
        """The same task computing in ``dtype`` (params stay float32)."""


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
    """FLOPs per step from XLA's cost analysis of the ``compiled`` step, with the mesh's device count and the device's
    peak for ``compute_dtype``."""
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


@dataclasses.dataclass
class TrainingRun:
    """What a training run holds between steps: the task, mesh and shardings, the state and where it came
    from, the compiled step, the data feed and the data position after the last batch taken, the writers."""

    task: Task
    tcfg: TrainConfig
    cache: FeatureCache
    workdir: str
    mesh: Any
    state: Any
    source: str
    step_fn: Any
    eval_fn: Any
    frozen: Any
    base_key: Any
    feed: DevicePrefetch
    data_state: Any
    ckpt: Checkpoints
    writer: MetricsWriter
    meta: dict
    perf: StepPerformance | None = None
    step: int = 0
    metrics: dict = dataclasses.field(default_factory=dict)  # the last logged metrics (floats)
    stopped_by: str | None = None

    def save(self, step: int) -> None:
        """Checkpoint the state at ``step`` with the run's metadata and the data loader's position."""
        self.ckpt.save(step, self.state, dict(self.meta, step=step, data_state=self.data_state))


def set_up(task: Task, optim: OptimConfig, tcfg: TrainConfig, cache: FeatureCache, workdir: str, *, config_json: dict | None,
           resume: str | None, init_from: str | None, num_devices: int | None, tensorboard: bool) -> TrainingRun:
    """The mesh, the data, the state (the workdir's latest checkpoint, else ``resume``, else ``init_from``'s
    params, else a fresh init), the jitted step and eval functions, the feed and the writers."""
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
    init_key = jax.random.fold_in(jax.random.key(tcfg.seed), 2**31 - 1)
    create = lambda k, b: TrainState.create(task.init_params(k, b), tx)
    shapes = jax.eval_shape(create, init_key, sample)
    state_sh = state_shardings(mesh, shapes, tcfg.state_sharding)  # replicated, or split over data (FSDP)
    # what a checkpoint restores into, from shapes alone (the trace is the one a fresh init then runs)
    target = jax.tree.map(lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh), shapes, state_sh)
    ckpt = Checkpoints(os.path.join(workdir, "checkpoints"), keep=tcfg.keep)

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
        state, meta = restore_from(find_checkpoints(resume))
        it.set_state(meta["data_state"])
        source = f"resume {resume} step {int(state.step)}"
    elif init_from:
        loaded, _ = restore_from(find_checkpoints(init_from))
        state = jax.jit(lambda p: TrainState.create(p, tx), out_shardings=state_sh)(loaded.params)
        source = f"init-from {init_from}"
    else:  # init and the optimiser state in one program; a restored run compiles neither
        state = jax.jit(create, out_shardings=state_sh)(init_key, sample)
        source = "scratch"
    log.info("starting from %s", source)
    # replicated on the mesh; via jit so that it also works when the mesh spans several processes
    frozen = None if task.frozen is None else jax.jit(lambda f: f, out_shardings=repl)(task.frozen)
    base_key = jax.jit(lambda: jax.random.key(tcfg.seed), out_shardings=repl)()  # global (multi-process) array
    # batches read and transferred ahead of the step (two deep); each carries the data position after it
    feed = DevicePrefetch(it, lambda local: global_batch(local, mesh), tcfg.prefetch)
    return TrainingRun(task, tcfg, cache, workdir, mesh, state, source,
               step_fn=jit_step(task, tx, optim.ema_decay, tcfg, mesh, state_sh),
               eval_fn=jax.jit(task.loss, in_shardings=(state_sh.ema_params, repl, data, repl), out_shardings=(repl, repl)),
               frozen=frozen, base_key=base_key, feed=feed, data_state=it.get_state(), ckpt=ckpt,
               writer=MetricsWriter(os.path.join(workdir, "metrics.jsonl"), os.path.join(workdir, "tensorboard") if tensorboard else None),
               meta={"task": task.name, "config": config_json or {}, "cache": os.path.abspath(cache.path)}, step=int(state.step))


def compile_step(run: TrainingRun) -> Any:
    """Compile the step ahead, on the run's first batch (XLA's cost analysis gives its FLOPs); returns that
    batch, or None when the run has no step left."""
    if run.step >= run.tcfg.steps:
        return None
    batch, run.data_state = next(run.feed)
    run.step_fn = run.step_fn.lower(run.state, run.frozen, batch, run.base_key).compile()
    run.perf = step_performance(run.step_fn, run.mesh, run.tcfg.compute_dtype)
    return batch


# ------------------------------------------------------------------------------------------------ periodic actions
# Each runs after a step (``after_step(run)``) and, whatever ends the loop, ``close(run)`` (CLU's periodic actions).

class Profile:
    """A ``jax.profiler`` trace of steps ``a + 1 .. b`` in ``WORKDIR/profile``."""

    def __init__(self, window: tuple[int, int]):
        self.a, self.b = window
        self.tracing = False

    def before_step(self, run: TrainingRun) -> None:
        """Start the profiler trace when the run reaches the first profiled step."""
        if run.step == self.a and not self.tracing:
            jax.profiler.start_trace(os.path.join(run.workdir, "profile"))
            self.tracing = True

    def after_step(self, run: TrainingRun, metrics) -> None:
        """Stop the trace after the last profiled step and say where it is."""
        if self.tracing and run.step >= self.b:
            jax.block_until_ready(metrics)
            self.close(run)
            log.info("profile of steps %d-%d written to %s", self.a + 1, run.step, os.path.join(run.workdir, "profile"))

    def close(self, run: TrainingRun) -> None:
        """Stop a trace still running."""
        if self.tracing:
            jax.profiler.stop_trace()
            self.tracing = False


class LogMetrics:
    """Every ``every`` steps and at the last: the metrics (a non-finite loss stops the run, naming the last good
    checkpoint), the step time, windows/s and FLOP rates to metrics.jsonl, the progress bar."""

    def __init__(self, run: TrainingRun, every: int, progress: bool):
        self.every = every
        self.bar = tqdm(total=run.tcfg.steps, initial=run.step, disable=not progress or jax.process_index() != 0, unit="step")
        self.last_t, self.last_step = time.perf_counter(), run.step

    def after_step(self, run: TrainingRun, metrics) -> None:
        """Every ``every`` steps and at the last: the metrics to floats, a non-finite loss stopped with the last good
        checkpoint named, the row written."""
        if run.step % self.every == 0 or run.step == run.tcfg.steps:
            run.metrics = to_floats(metrics)
            if not np.isfinite(run.metrics["loss"]):
                good = run.ckpt.latest_step()
                raise TrainingError(f"non-finite loss ({run.metrics['loss']}) at step {run.step}; last good checkpoint: "
                                    f"{os.path.join(run.ckpt.directory, str(good)) if good is not None else 'none'}")
            now = time.perf_counter()
            step_s = max(now - self.last_t, 1e-9) / (run.step - self.last_step)
            rate = run.tcfg.batch_size / step_s
            self.last_t, self.last_step = now, run.step
            run.writer.write(run.step, run.metrics, windows_per_s=round(rate, 2), **run.perf.row(step_s))
            self.bar.set_postfix(loss=f"{run.metrics['loss']:.4f}", win_s=f"{rate:.0f}")
        self.bar.update(1)

    def close(self, run: TrainingRun) -> None:
        """Close the progress bar."""
        self.bar.close()


class Evaluate:
    """Every ``every`` steps: the validation loss of the EMA params (``evaluate``) to metrics.jsonl."""

    def __init__(self, every: int):
        self.every = every

    def after_step(self, run: TrainingRun, metrics) -> None:
        """Every ``every`` steps: the validation split's loss with the EMA params, written to the metrics."""
        if self.every and run.step % self.every == 0 and "val" in run.cache.splits:
            run.writer.write(run.step, evaluate(run.eval_fn, run.state.ema_params, run.frozen, run.cache, run.task, run.tcfg,
                                                run.mesh, run.base_key))


class SaveCheckpoint:
    """Every ``every`` steps and at the last: a checkpoint of the state and the data position."""

    def __init__(self, every: int):
        self.every = every

    def after_step(self, run: TrainingRun, metrics) -> None:
        """Every ``every`` steps and at the last: save a checkpoint."""
        if run.step % self.every == 0 or run.step == run.tcfg.steps:
            run.save(run.step)


class StopOnSignal:
    """SIGINT / SIGTERM: save the step (unless just saved) and stop after it; the handlers are restored at close."""

    def __init__(self):
        self.flag, self.previous = _stop_signals()

    def after_step(self, run: TrainingRun, metrics) -> None:
        """After SIGINT / SIGTERM: save this step (when not saved) and stop the run."""
        if self.flag["stop"]:
            if run.ckpt.latest_step() != run.step:
                run.save(run.step)
            log.warning("%s: saved step %d and stopped", self.flag["stop"], run.step)
            run.stopped_by = self.flag["stop"]

    def close(self, run: TrainingRun) -> None:
        """Restore the signal handlers there were before."""
        for s, h in self.previous.items():
            signal.signal(s, h)


def train(task: Task, optim: OptimConfig, tcfg: TrainConfig, cache: FeatureCache | str, workdir: str, *,
          config_json: dict | None = None, resume: str | None = None, init_from: str | None = None,
          num_devices: int | None = None, progress: bool = True, tensorboard: bool = False,
          profile: tuple[int, int] | None = None) -> dict:
    """TrainingRun (or continue) a training run in ``workdir``; returns a summary: ``set_up``, ``compile_step``, then
    the steps, each followed by the periodic actions (profile, log, eval, checkpoint, signals).

    ``profile=(a, b)``: a ``jax.profiler`` trace of steps ``a + 1 .. b`` written to ``workdir/profile``
    (TensorBoard's profile plugin or Perfetto read it). Every logged row of ``metrics.jsonl`` has the
    step time, windows/s, the step's FLOPs (XLA's cost analysis of the compiled step, over all devices)
    and the achieved TFLOP/s; on an accelerator of known peak (``magjax.train.accelerators``) also
    ``mfu``, the fraction of the devices' peak.
    """
    cache = FeatureCache(cache) if isinstance(cache, str) else cache
    run = set_up(task, optim, tcfg, cache, workdir, config_json=config_json, resume=resume, init_from=init_from,
                 num_devices=num_devices, tensorboard=tensorboard)
    if profile is not None and not 0 <= profile[0] < profile[1]:
        raise MagjaxError(f"--profile {profile[0]}:{profile[1]}: give STEP_A:STEP_B with 0 <= STEP_A < STEP_B")
    batch = compile_step(run)
    tracer = Profile(profile) if profile is not None else None
    actions = [a for a in (tracer, LogMetrics(run, tcfg.log_every, progress), Evaluate(tcfg.eval_every),
                           SaveCheckpoint(tcfg.ckpt_every), StopOnSignal()) if a is not None]
    try:
        while run.step < tcfg.steps and run.stopped_by is None:
            if batch is None:
                batch, run.data_state = next(run.feed)
            if tracer is not None:
                tracer.before_step(run)
            run.state, metrics = run.step_fn(run.state, run.frozen, batch, run.base_key)
            batch = None
            run.step += 1
            for action in actions:
                action.after_step(run, metrics)
    finally:
        for action in actions:
            if hasattr(action, "close"):
                action.close(run)
        run.ckpt.close()
    return {"step": run.step, "source": run.source, "last_metrics": run.metrics, "stopped_by": run.stopped_by, "state": run.state}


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
