"""``load_model``: a ``magjax train mmag`` workdir as a ``GestureModel``, read without the training
machinery. The checkpoint's metadata records the stage-2 config as trained (``effective``: the model, the
stage-2 settings, the normalisations, the stage-1 workdir, the features, the vocabulary and the speakers;
a run that did not record the last three reads them from the feature cache it was trained on); the EMA
params of both stages are restored into shapes from ``jax.eval_shape`` of the modules' init, and no
optimiser state is read.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp

from magjax.core.checkpoint import find_checkpoints
from magjax.core.config import to_dataclass
from magjax.core.errors import ModelFileError
from magjax.data.cache import FeatureCache
from magjax.features.text import Vocabulary
from magjax.models.configs import FGDConfig, MMAGConfig, MTAVAEConfig
from magjax.models.fgd_encoder import FGDAutoencoder
from magjax.models.mar import MMAG, init_params
from magjax.models.motion_vae import MTAVAE
from magjax.readers.speakers import SpeakerSet
from magjax.trained.model import FeatureSpec, GestureModel, MotionCodec, per_dim

#: the command that trains each kind of run a checkpoint records (its ``task`` metadata)
TRAINED_BY = {"mtavae": "magjax train vae", "mmag": "magjax train mmag", "fgd": "magjax train evaluator"}


def read_kind(workdir: str) -> tuple[str, dict]:
    """The kind of run in ``workdir`` (``mtavae``, ``mmag`` or ``fgd``) and its checkpoint's metadata."""
    ck = find_checkpoints(workdir)
    try:
        meta = ck.read_meta()
    finally:
        ck.close()
    kind = meta.get("task")
    if kind not in TRAINED_BY:
        raise ModelFileError(f"{workdir}: a {kind!r} checkpoint, not one of magjax train's")
    return kind, meta


def _restore(workdir: str, abstract):
    ck = find_checkpoints(workdir)
    try:
        return ck.restore_params(abstract)
    finally:
        ck.close()


def _model_run(workdir: str, kind: str, config_cls, needs: str):
    """(the model config, the checkpoint's metadata) of a ``kind`` run in ``workdir``; another kind is an error
    saying ``needs``, a run without its model config one saying how to retrain it."""
    found, meta = read_kind(workdir)
    if found != kind:
        raise ModelFileError(f"{workdir}: a {found!r} checkpoint; {needs}")
    conf = meta.get("config") or {}
    if "model" not in conf:
        raise ModelFileError(f"{workdir}: the checkpoint does not record its model config; retrain it with {TRAINED_BY[kind]}")
    return to_dataclass(config_cls, conf["model"]), meta


def load_codec(workdir: str, latent_shift, latent_scale) -> MotionCodec:
    """The stage-1 run in ``workdir`` (``magjax train vae``) as a ``MotionCodec`` with these latent
    normalisations (floats or [C])."""
    cfg, _ = _model_run(workdir, "mtavae", MTAVAEConfig, "the stage-2 run's stage 1 must be a magjax train vae workdir")
    module = MTAVAE(cfg)
    zeros = {p.name: jnp.zeros((1, 16, p.dim)) for p in cfg.specs}
    abstract = jax.eval_shape(lambda k: module.init(k, zeros)["params"], jax.random.key(0))
    c = len(cfg.parts) * cfg.vae.code_dim
    return MotionCodec(cfg, _restore(workdir, abstract), per_dim(latent_shift, c, "latent_shift"),
                       per_dim(latent_scale, c, "latent_scale"))


def load_fgd(workdir: str, *, needs: str) -> tuple[FGDConfig, object, int]:
    """A ``magjax train evaluator`` run in ``workdir``: (its ``FGDConfig``, EMA params, step); another kind of run is
    an error saying ``needs``."""
    cfg, meta = _model_run(workdir, "fgd", FGDConfig, needs)
    module = FGDAutoencoder(cfg)
    abstract = jax.eval_shape(lambda k: module.init(k, jnp.zeros((1, 32, 330)))["params"], jax.random.key(0))
    return cfg, _restore(workdir, abstract), int(meta.get("step", 0))


def _features_and_speakers(workdir: str, meta: dict, eff: dict, cfg: MMAGConfig) -> tuple[FeatureSpec, SpeakerSet]:
    """What the run recorded of its features, vocabulary and speakers; a run that did not record them reads them
    from the feature cache it was trained on."""
    shift, scale = eff.get("feature_shift", 0.0), eff.get("feature_scale", 1.0)
    if {"features", "speakers", "vocab"} <= set(eff):
        vocab = Vocabulary(tuple(eff["vocab"])) if eff["vocab"] is not None else None
        low = cfg.fusion.low_dim
        features = FeatureSpec(int(eff["features"]["mfcc_dim"]), per_dim(shift, low, "feature_shift"),
                               per_dim(scale, low, "feature_scale"), eff["features"]["hubert"], vocab)
        return features, SpeakerSet.from_json(eff["speakers"])
    if not os.path.isdir(meta.get("cache", "")):
        raise ModelFileError(f"{workdir}: the feature cache it was trained on is not at {meta.get('cache')!r} (this run "
                             "reads its features and speakers from it); put it back there")
    cache = FeatureCache(meta["cache"])
    features = FeatureSpec.from_manifest(cache.manifest, cache.vocab() if cfg.fusion.text else None, shift, scale)
    if features.feature_shift.shape != (cfg.fusion.low_dim,):
        raise ModelFileError(f"{workdir}: its feature cache {meta['cache']} gives {features.feature_shift.shape[0]} low-level "
                             f"audio features, the model takes {cfg.fusion.low_dim}; is it the cache the run was trained on?")
    return features, SpeakerSet.from_json(cache.manifest["speakers"])


def load_model(workdir: str, *, needs: str = "generation needs a stage-2 (magjax train mmag) workdir") -> GestureModel:
    """The stage-2 run in ``workdir`` (or its ``checkpoints/`` folder) as a ``GestureModel``. Another kind of
    run is an error saying ``needs``; a missing, damaged or incomplete checkpoint, a missing stage-1 run or
    feature cache, an error naming it."""
    kind, meta = read_kind(workdir)
    if kind != "mmag":
        raise ModelFileError(f"{workdir}: a {kind!r} checkpoint; {needs}")
    eff = (meta.get("config") or {}).get("effective") or {}
    if not {"model", "stage2", "vae", "latent_scale"} <= set(eff):
        raise ModelFileError(f"{workdir}: the checkpoint does not record its effective config; retrain it with magjax train mmag")
    cfg = to_dataclass(MMAGConfig, eff["model"])
    stage2 = eff["stage2"]
    features, speakers = _features_and_speakers(workdir, meta, eff, cfg)
    codec = load_codec(eff["vae"], eff.get("latent_shift", 0.0), eff["latent_scale"])
    module = MMAG(cfg)
    params = _restore(workdir, jax.eval_shape(lambda k: init_params(module, k), jax.random.key(0)))
    return GestureModel(cfg, params, codec, features, speakers,
                        int(stage2["seed_frames"]), int(stage2["diffusion_steps"]), str(stage2["schedule"]),
                        os.path.abspath(workdir), module)
