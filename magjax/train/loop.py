"""The training loop every stage runs: mesh, data, init, resume, jitted steps, eval, checkpoints, logs.

A *task* supplies what differs between stages::

    name: str                                  # recorded in checkpoints; a stage refuses another's
    fields: tuple[str, ...]                    # features the loader reads
    frozen                                     # pytree of non-trained inputs (None when there are none)
    init_params(key, batch) -> params
    loss(params, frozen, batch, key) -> (loss, metrics)   # pure; all randomness from key

Resume order: the workdir's own latest checkpoint, else ``resume`` (another run's full state and data
position), else ``init_from`` (params only), else scratch. SIGINT/SIGTERM save a checkpoint and stop.
A non-finite loss stops the run, naming the step and the last good checkpoint.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from typing import Any, Protocol

import jax
import numpy as np
from tqdm import tqdm

from magjax.data.cache import FeatureCache
from magjax.data.loader import train_batches
from magjax.errors import MagjaxError, ModelFileError
from magjax.train.checkpoint import Checkpoints, find_checkpoints
from magjax.train.configs import OptimConfig, TrainConfig
from magjax.train.metrics import MetricsWriter, to_floats
from magjax.train.optim import make_optimizer
from magjax.train.sharding import batch_sharded, global_batch, make_mesh, replicated
from magjax.train.state import TrainState, make_step

log = logging.getLogger(__name__)


class TrainingError(MagjaxError):
    """A run that cannot continue (non-finite loss, wrong checkpoint kind)."""


class Task(Protocol):
    name: str
    fields: tuple[str, ...]
    frozen: Any

    def init_params(self, key, batch) -> Any: ...

    def loss(self, params, frozen, batch, key) -> tuple[jax.Array, dict]: ...


def _stop_signals():
    flag = {"stop": None}

    def handler(signum, _frame):
        flag["stop"] = signal.Signals(signum).name

    if threading.current_thread() is not threading.main_thread():
        return flag, {}  # signal handlers can only be installed from the main thread
    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    return flag, previous


def train(task: Task, optim: OptimConfig, tcfg: TrainConfig, cache: FeatureCache | str, workdir: str, *,
          config_json: dict | None = None, resume: str | None = None, init_from: str | None = None,
          num_devices: int | None = None, progress: bool = True, tensorboard: bool = False) -> dict:
    """Run (or continue) a training run in ``workdir``; returns a summary."""

    cache = FeatureCache(cache) if isinstance(cache, str) else cache
    os.makedirs(workdir, exist_ok=True)
    mesh = make_mesh(num_devices)
    if tcfg.batch_size % mesh.size:
        raise MagjaxError(f"batch size {tcfg.batch_size} is not divisible by the {mesh.size} devices of the mesh")
    repl, data = replicated(mesh), batch_sharded(mesh)
    tx = make_optimizer(optim)
    batches = lambda: train_batches(cache, "train", task.fields, tcfg.batch_size, seed=tcfg.seed)
    it = batches()
    sample = next(batches())  # a probe iterator: shapes for init, the real one stays at its start
    base_key = jax.random.key(tcfg.seed)
    init_key = jax.random.fold_in(base_key, 2**31 - 1)
    # init and the optimiser state in one program; a run restored from a checkpoint compiles neither
    init_state = jax.jit(lambda k, b: TrainState.create(task.init_params(k, b), tx), out_shardings=repl)
    # what a checkpoint restores into, from shapes alone (the trace is the one init_state then runs)
    target = jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=repl), jax.eval_shape(init_state, init_key, sample))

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
        state = jax.jit(lambda p: TrainState.create(p, tx), out_shardings=repl)(loaded.params)
        source = f"init-from {init_from}"
    else:
        state = init_state(init_key, sample)
    log.info("starting from %s", source)

    step_fn = jax.jit(make_step(task.loss, tx, optim.ema_decay), in_shardings=(repl, repl, data, repl),
                      out_shardings=(repl, repl), donate_argnums=(0,))
    eval_fn = jax.jit(task.loss, in_shardings=(repl, repl, data, repl), out_shardings=(repl, repl))
    # replicated on the mesh; via jit so that it also works when the mesh spans several processes
    frozen = None if task.frozen is None else jax.jit(lambda f: f, out_shardings=repl)(task.frozen)
    base_key = jax.jit(lambda: jax.random.key(tcfg.seed), out_shardings=repl)()  # global (multi-process) array
    writer = MetricsWriter(os.path.join(workdir, "metrics.jsonl"), os.path.join(workdir, "tensorboard") if tensorboard else None)
    meta_base = {"task": task.name, "config": config_json or {}, "cache": os.path.abspath(cache.path)}

    def save(step):
        ckpt.save(step, state, dict(meta_base, step=step, data_state=it.get_state()))

    step = int(state.step)
    flag, previous = _stop_signals()
    bar = tqdm(total=tcfg.steps, initial=step, disable=not progress or jax.process_index() != 0, unit="step")
    last_t, last_step, last = time.perf_counter(), step, {}
    try:
        while step < tcfg.steps:
            batch = global_batch(next(it), mesh)
            state, metrics = step_fn(state, frozen, batch, base_key)
            step += 1
            if step % tcfg.log_every == 0 or step == tcfg.steps:
                last = to_floats(metrics)
                if not np.isfinite(last["loss"]):
                    good = ckpt.latest_step()
                    raise TrainingError(f"non-finite loss ({last['loss']}) at step {step}; last good checkpoint: "
                                        f"{os.path.join(ckpt.directory, str(good)) if good is not None else 'none'}")
                now = time.perf_counter()
                rate = (step - last_step) * tcfg.batch_size / max(now - last_t, 1e-9)
                last_t, last_step = now, step
                writer.write(step, last, windows_per_s=round(rate, 2))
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
        for k, v in to_floats(m).items():
            sums[k] = sums.get(k, 0.0) + v
        n += 1
    return {f"val/{k}": v / n for k, v in sums.items()} if n else {}
