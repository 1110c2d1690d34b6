import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest
from train_setup import small_task

from magjax.core.errors import ModelFileError
from magjax.data.cache import FeatureCache
from magjax.data.prepare import prepare
from magjax.readers.configs import Beat2DataConfig, PrepareConfig
from magjax.train.loop import TrainingError, train
from magjax.train.metrics import read_metrics

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.fixture(scope="module")
def cache(tiny_corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("vae_cache") / "c"
    prepare(Beat2DataConfig(root=str(tiny_corpus)), PrepareConfig(features=("motion",), window=32, stride=16), str(out), progress=False)
    return FeatureCache(out)


def _leaves(state):
    return [np.asarray(x) for x in jax.tree.leaves(state.params)]


@pytest.mark.slow
def test_one_device_equals_eight(cache, tmp_path):
    """Same losses and params after 3 steps on 1 and on 8 devices (see ``_assert_same_training``)."""
    assert jax.device_count() == 8
    task, optim, tcfg = small_task(steps=3)
    one = train(task, optim, tcfg, cache, str(tmp_path / "one"), num_devices=1, progress=False)
    eight = train(task, optim, tcfg, cache, str(tmp_path / "eight"), num_devices=8, progress=False)
    assert len(eight["state"].params["lower_vae"]["encoder"]["main_0"]["kernel"].sharding.device_set) == 8
    _assert_same_training(tmp_path / "one", tmp_path / "eight", _flat(one["state"].params), _flat(eight["state"].params))


def _flat(params) -> dict:
    return {"/".join(str(getattr(k, "key", k)) for k in path): np.asarray(v) for path, v in jax.tree_util.tree_flatten_with_path(params)[0]}


def _assert_same_training(workdir_a, workdir_b, params_a: dict, params_b: dict):
    """Two runs of one task on different device layouts trained alike: every step's loss (rel 1e-5) and
    gradient norm (rel 1e-4) agree, and so do the final params at atol 2e-4 = 0.2 x the peak learning rate.

    Why the params get that much: the cross-device gradient sum adds in another order, and Adam divides by
    the root of the second moment, so float noise moves a parameter by up to ~lr per step wherever its
    gradient is near zero (seen: 1.1e-4 after 4 steps). A wrong split of the batch changes the losses at
    the first step and the params by ~lr everywhere.
    """
    ra, rb = read_metrics(str(workdir_a / "metrics.jsonl")), read_metrics(str(workdir_b / "metrics.jsonl"))
    assert [r["step"] for r in ra] == [r["step"] for r in rb] and ra
    for a, b in zip(ra, rb, strict=True):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5) and a["grad_norm"] == pytest.approx(b["grad_norm"], rel=1e-4)
    assert set(params_a) == set(params_b)
    for k in params_a:
        np.testing.assert_allclose(params_a[k], params_b[k], rtol=0, atol=2e-4, err_msg=k)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_train_like_one(cache, tmp_path):
    """Two processes joined by jax.distributed (gloo), each feeding half of every global batch, train like one
    process over two devices: the same per-device batch (so the same GEMM shapes on every machine), only the
    process boundary between them. (Against one device the per-device GEMMs differ in their last bits, and
    Adam grows that into 2e-4 of the gradient norm by step 3 on some CPUs: the device-count equivalence is
    ``test_one_device_equals_eight``'s, at the first steps.)"""
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([HERE, os.path.dirname(HERE), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "dist.npz"
    procs = [subprocess.Popen([sys.executable, os.path.join(HERE, "dist_worker.py"), str(port), str(i), cache.path,
                               str(tmp_path / "dist"), str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for i in range(2)]
    logs = [p.communicate(timeout=300)[0].decode(errors="replace") for p in procs]
    assert all(p.returncode == 0 for p in procs), logs[0][-3000:] + logs[1][-3000:]
    task, optim, tcfg = small_task()
    single = train(task, optim, tcfg, cache, str(tmp_path / "single"), num_devices=2, progress=False)["state"]
    with np.load(out) as dist:
        _assert_same_training(tmp_path / "dist", tmp_path / "single", dict(dist), _flat(single.params))


def test_the_tiny_config_loss_falls(stage2):
    """configs/mtavae_beat2.py:vae,tiny as shipped (all three parts) through ``magjax train vae``: the stage-2
    fixture's stage 1, 60 steps on the synthetic corpus; the reconstruction terms fall by more than half."""
    rows = read_metrics(str(stage2 / "vae" / "metrics.jsonl"))
    assert [r["step"] for r in rows] == list(range(5, 61, 5))
    rec = lambda r: r["upper/rec"] + r["hands/rec"] + r["lower/rec"]
    first, last = np.mean([rec(r) for r in rows[:3]]), np.mean([rec(r) for r in rows[-3:]])
    assert last < 0.5 * first, (first, last)


# The tests below check checkpoints and stops, not sharding (test_one_device_equals_eight does that): one device
# spares them the 8-device compile and orbax's per-device slices at the first save.
def test_non_finite_loss_stops_with_the_step(cache, tmp_path):
    task, optim, tcfg = small_task(steps=4, parts=("upper",))
    real = task.loss

    def poisoned(params, frozen, batch, key):
        loss, m = real(params, frozen, batch, key)
        return loss * jax.numpy.nan, m

    task.loss = poisoned
    with pytest.raises(TrainingError, match="non-finite loss .* at step 1; last good checkpoint: none"):
        train(task, optim, tcfg, cache, str(tmp_path / "w"), progress=False, num_devices=1)


def test_checkpoint_of_another_stage_is_refused(cache, tmp_path):
    task, optim, tcfg = small_task(steps=1, parts=("upper",))
    train(task, optim, tcfg, cache, str(tmp_path / "w"), progress=False, num_devices=1)
    other, _, _ = small_task(steps=1, parts=("upper",))
    other.name = "mmag"
    with pytest.raises(ModelFileError, match="a 'mtavae' checkpoint, but this run trains 'mmag'"):
        train(other, optim, tcfg, cache, str(tmp_path / "w"), progress=False, num_devices=1)
    with pytest.raises(ModelFileError, match="checkpoint directory not found"):
        train(task, optim, tcfg, cache, str(tmp_path / "new"), resume=str(tmp_path / "nowhere"), progress=False, num_devices=1)


def test_init_from_takes_params_and_a_fresh_optimiser(cache, tmp_path):
    task, optim, tcfg = small_task(steps=1, parts=("upper",))
    a = train(task, optim, tcfg, cache, str(tmp_path / "a"), progress=False, num_devices=1)
    b = train(task, optim, tcfg.__class__(**{**tcfg.__dict__, "steps": 0}), cache, str(tmp_path / "b"),
              init_from=str(tmp_path / "a"), progress=False, num_devices=1)
    assert b["source"].startswith("init-from") and int(b["state"].step) == 0
    for x, y in zip(_leaves(a["state"]), _leaves(b["state"]), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_sigkill_at_any_moment_resumes_bitwise(cache, tmp_path):
    """A run killed with SIGKILL twice (once while orbax writes a checkpoint, once at a random moment) and
    stopped once with SIGTERM (which saves) resumes from its last complete checkpoint each time and ends
    bitwise equal to an uninterrupted run."""
    import random
    import signal
    import time

    steps = 12
    task, optim, tcfg = small_task(steps=steps, parts=("upper",))
    tcfg = tcfg.__class__(**{**tcfg.__dict__, "ckpt_every": 1, "keep": 3})
    ref = train(task, optim, tcfg, cache, str(tmp_path / "ref"), progress=False, num_devices=1)
    work = tmp_path / "killed"
    ckdir = work / "checkpoints"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([HERE, os.path.dirname(HERE), os.environ.get("PYTHONPATH", "")])}
    rnd = random.Random(0)
    listing = lambda: set(os.listdir(ckdir)) if ckdir.exists() else set()
    kills = []
    for mode in ("during save", "random", "sigterm"):
        ckpt_every = 1000 if mode == "sigterm" else 1  # SIGTERM's checkpoint is then the signal's own save
        proc = subprocess.Popen([sys.executable, os.path.join(HERE, "kill_worker.py"), str(cache.path), str(work), str(steps),
                                 str(ckpt_every)],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        before, deadline = listing(), time.time() + 120
        if mode == "during save":  # as soon as a temporary (incomplete) checkpoint directory shows
            while time.time() < deadline and not any("tmp" in d for d in listing()):
                time.sleep(0.001)
        elif mode == "random":
            while time.time() < deadline and not listing() - before:
                time.sleep(0.01)
            time.sleep(rnd.uniform(0.0, 0.5))
        else:  # SIGTERM once the step function is running (the metrics file grows)
            metrics = work / "metrics.jsonl"
            size = metrics.stat().st_size if metrics.exists() else 0
            while time.time() < deadline and not (metrics.exists() and metrics.stat().st_size > size):
                time.sleep(0.01)
        seen = sorted(listing())
        proc.send_signal(signal.SIGTERM if mode == "sigterm" else signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
        kills.append((mode, seen))
        if mode == "sigterm":
            assert proc.returncode == 0 and "stopped_by SIGTERM" in out, err[-2000:]
            stopped = int(out.split("ended at step ")[1].split()[0])
            assert stopped < steps and str(stopped) in listing()  # saved where it stopped
        else:
            assert proc.returncode == -signal.SIGKILL, err[-2000:]
    assert any("tmp" in d for d in kills[0][1]), f"the first kill did not land during a save: {kills[0][1]}"
    done = train(task, optim, tcfg, cache, str(work), progress=False, num_devices=1)
    assert done["source"] == f"workdir step {stopped}" and done["step"] == steps
    assert sorted(int(d) for d in os.listdir(ckdir) if d.isdigit()) == [steps - 2, steps - 1, steps]  # keep=3, no leftovers
    assert [r["step"] for r in read_metrics(str(work / "metrics.jsonl"))][-3:] == [steps - 2, steps - 1, steps]
    for x, y in zip(_leaves(ref["state"]), _leaves(done["state"]), strict=True):
        np.testing.assert_array_equal(x, y)


def test_orbax_advice_on_a_schedule_magjax_chose_is_not_shown(caplog):
    """Checkpoints are saved synchronously by design; orbax's "waiting for the previous save ... checkpoint less
    frequently" warning about that is dropped, its other warnings are not."""
    import logging

    from absl import logging as absl_logging

    import magjax.core.checkpoint  # noqa: F401 - installs the filter

    with caplog.at_level(logging.WARNING, logger="absl"):
        absl_logging.warning("Waiting for previous save to complete took %f seconds. If this number is high, consider "
                             "checkpointing less frequently.", 1.5)
        absl_logging.warning("another orbax warning")
    assert "Waiting for previous save" not in caplog.text and "another orbax warning" in caplog.text
