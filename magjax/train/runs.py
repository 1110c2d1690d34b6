"""Training runs as the library sees them: a stage trained from its config (``train_stage``) and a
finished run loaded back (``load_run``), the one path the CLI, the demo, generation, evaluation and
conversion use.

Stages and what their workdirs hold (``Run.kind`` is the name recorded in the checkpoint)::

    stage       kind     task          trained by
    vae         mtavae   MTAVAETask    magjax train vae        (stage 1: the part VAEs)
    mmag        mmag     MMAGTask      magjax train mmag       (stage 2, over a stage-1 run)
    evaluator   fgd      FGDTask       magjax train evaluator  (the FGD feature network)

A loaded run restores its EMA params only, into shapes from ``jax.eval_shape`` of the task's init: no
optimiser state is built or read.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import ml_collections

from magjax.core.checkpoint import find_checkpoints
from magjax.core.config import load_config, to_dataclass
from magjax.core.errors import ModelFileError
from magjax.data.cache import FeatureCache
from magjax.models.configs import FGDConfig, LossWeights, MTAVAEConfig
from magjax.train.configs import FGDLoss, OptimConfig, TrainConfig
from magjax.train.fgd_task import FGDTask
from magjax.train.loop import train
from magjax.train.mmag_task import build_task as build_mmag_task
from magjax.train.vae_task import MTAVAETask
from magjax.trained.load import TRAINED_BY

STAGES = {"vae": "mtavae", "mmag": "mmag", "evaluator": "fgd"}  # magjax train STAGE -> the kind it records


@dataclasses.dataclass(frozen=True)
class Run:
    """A finished (or interrupted) training run: ``task`` rebuilt from the recorded config, its EMA
    ``params``, ``config`` (the config as trained, a ConfigDict), ``cache`` (the feature cache it was
    trained on; None for stage 1 and the evaluator, which do not need it to run) and ``meta`` (the
    checkpoint's metadata: step, data position, effective settings)."""

    workdir: str
    kind: str
    task: Any
    params: Any
    config: ml_collections.ConfigDict
    cache: FeatureCache | None
    meta: dict

    @property
    def step(self) -> int:
        """The step of the run's latest checkpoint (0 without one)."""
        return int(self.meta.get("step", 0))

    def gesture_model(self):
        """A stage-2 run as inference holds it (``magjax.trained.GestureModel``; ``magjax.trained.load_model``
        reads the same from the workdir without building the task)."""
        if self.kind != "mmag":
            raise ModelFileError(f"{self.workdir}: a {self.kind!r} run; a GestureModel is made of a stage-2 (magjax train mmag) run")
        vocab = self.cache.vocab() if self.task.cfg.fusion.text else None
        return self.task.gesture_model(self.params, self.cache.manifest, vocab, self.workdir)


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """What ``train_stage`` returns: the step reached, where it started from (``source``), the last
    logged metrics, the signal that stopped it (or None), and the task and EMA params it ended with."""

    workdir: str
    stage: str
    step: int
    source: str
    metrics: dict
    stopped_by: str | None
    task: Any
    params: Any


def stage_task(stage: str, cfg: ml_collections.ConfigDict, cache: FeatureCache, vae: str | None = None) -> tuple[Any, dict]:
    """The task of ``stage`` for a config and a cache, and the config JSON its checkpoints record."""
    if stage == "vae":
        task = MTAVAETask.for_cache(to_dataclass(MTAVAEConfig, cfg.model), to_dataclass(LossWeights, cfg.loss), cache)
        cfg = ml_collections.ConfigDict(cfg.to_dict())
        cfg.model.embed_dim = task.cfg.embed_dim  # the width the cache's embedder gave
        return task, json.loads(cfg.to_json())
    if stage == "evaluator":
        cache.require(FGDTask.fields, "train")
        return FGDTask(to_dataclass(FGDConfig, cfg.model), to_dataclass(FGDLoss, cfg.loss)), json.loads(cfg.to_json())
    if stage == "mmag":
        if not vae:
            raise ModelFileError("stage 2 trains over a stage-1 run: give its workdir (--vae, from magjax train vae)")
        stage1 = load_run(vae, "mtavae", needs="stage 2 needs a stage-1 (magjax train vae) workdir")
        task, effective = build_mmag_task(cfg, cache, stage1.task, stage1.params, vae)
        return task, {"config": json.loads(cfg.to_json()), "effective": effective}
    raise ValueError(f"unknown stage {stage!r}; stages: {', '.join(STAGES)}")


def train_stage(stage: str, config: ml_collections.ConfigDict | str, data: str, workdir: str, *, overrides=(),
                vae: str | None = None, resume: str | None = None, init_from: str | None = None, devices: int | None = None,
                progress: bool = True, tensorboard: bool = False, profile: tuple[int, int] | None = None) -> TrainResult:
    """Train (or continue) ``stage`` (``vae``, ``mmag`` or ``evaluator``) on the feature cache ``data`` in
    ``workdir``. ``config`` is a ConfigDict or a spec (``configs/mtavae_beat2.py:vae,tiny``) loaded with
    ``overrides`` (``--config.a.b=v`` items). Re-running continues from the workdir's last checkpoint."""
    if isinstance(config, str):
        config = load_config(config, overrides, command=f"train {stage}")
    optim, tcfg = to_dataclass(OptimConfig, config.optim), to_dataclass(TrainConfig, config.train)  # config errors first
    cache = FeatureCache(data)
    task, config_json = stage_task(stage, config, cache, vae)
    out = train(task, optim, tcfg, cache, workdir,
                config_json=config_json, resume=resume, init_from=init_from, num_devices=devices, progress=progress,
                tensorboard=tensorboard, profile=profile)
    return TrainResult(workdir, stage, out["step"], out["source"], out["last_metrics"], out["stopped_by"], task,
                       out["state"].ema_params)


def _rebuild(kind: str, meta: dict, path: str) -> tuple[Any, ml_collections.ConfigDict, FeatureCache | None]:
    conf = meta.get("config") or {}
    if kind == "mmag":
        if not {"config", "effective"} <= set(conf):
            raise ModelFileError(f"{path}: the checkpoint does not record its config; retrain it with magjax train mmag")
        cfg, eff = ml_collections.ConfigDict(conf["config"]), conf["effective"]
        cache = FeatureCache(meta["cache"])
        stage1 = load_run(eff["vae"], "mtavae", needs="the stage-2 run's recorded stage 1 must be a magjax train vae workdir")
        task, _ = build_mmag_task(cfg, cache, stage1.task, stage1.params, eff["vae"], latent_scale=eff["latent_scale"],
                                  latent_shift=eff.get("latent_shift", 0.0), feature_shift=eff.get("feature_shift", 0.0),
                                  feature_scale=eff.get("feature_scale", 1.0))  # runs without feature_norm: raw features
        return task, cfg, cache
    if not {"model", "optim"} <= set(conf):
        raise ModelFileError(f"{path}: the checkpoint does not record its model config; retrain it with {TRAINED_BY[kind]}")
    cfg = ml_collections.ConfigDict(conf)
    if kind == "mtavae":
        return MTAVAETask(to_dataclass(MTAVAEConfig, conf["model"]), to_dataclass(LossWeights, conf.get("loss", {}))), cfg, None
    return FGDTask(to_dataclass(FGDConfig, conf["model"]), to_dataclass(FGDLoss, conf.get("loss", {}))), cfg, None


def load_run(workdir: str, expect: str | tuple[str, ...] | None = None, *, needs: str = "") -> Run:
    """The run in ``workdir`` (or its ``checkpoints/`` folder) as training holds it: task, EMA params, config and
    cache (stage 2's stage 1, ``magjax convert``, diagnostics); inference loads ``magjax.trained.load`` instead.

    ``expect``: the kind(s) the caller takes (``mtavae``, ``mmag``, ``fgd``); another kind is an error
    that says ``needs`` (e.g. "stage 2 needs a stage-1 (magjax train vae) workdir"). A missing,
    damaged or incomplete checkpoint is an error naming the workdir."""
    ck = find_checkpoints(workdir)
    try:
        meta = ck.read_meta()
        kind = meta.get("task")
        wanted = (expect,) if isinstance(expect, str) else expect
        if kind not in TRAINED_BY or (wanted and kind not in wanted):
            raise ModelFileError(f"{workdir}: a {kind!r} checkpoint; {needs or 'expected one of ' + ', '.join(wanted or TRAINED_BY)}")
        task, cfg, cache = _rebuild(kind, meta, workdir)
        abstract = jax.eval_shape(task.init_params, jax.random.key(0), task.example_batch())
        params = ck.restore_params(abstract)
    finally:
        ck.close()
    return Run(os.path.abspath(workdir), kind, task, params, cfg, cache, meta)
