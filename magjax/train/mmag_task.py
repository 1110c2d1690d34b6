"""Stage 2 as a training task: MMAG over the frozen stage-1 encoders' latents, with the diffusion loss.

Per step (all randomness from the step key): encode the window's parts with the frozen VAE
(latent means, standardised per dimension by ``latent_shift`` / ``latent_scale``), draw a MAR mask over
the non-seed frames, condition dropout and text dropout (``text_drop``: the window's words replaced by
"no transcript"), run the fusion block (on the audio features standardised by
``feature_shift`` / ``feature_scale``) and the transformer, repeat every token
``diffusion_mul`` times with independent (t, noise), and average the diffusion loss over the hidden tokens (paper eq. 5; MAR's
hybrid loss when the head learns its variance).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.config import to_dataclass
from magjax.core.conventions import ONSET_AMP_DIM
from magjax.core.errors import ConfigError
from magjax.data.cache import FeatureCache
from magjax.data.loader import WindowSource
from magjax.features.text import PAD
from magjax.models import flow
from magjax.models.configs import FusionConfig, MMAGConfig
from magjax.models.diffusion import Diffusion
from magjax.models.fusion import Fusion
from magjax.models.mar import MMAG, init_params
from magjax.models.masking import span_mask, training_mask
from magjax.models.motion_vae import MTAVAE
from magjax.readers.speakers import Speaker, SpeakerSet
from magjax.train.configs import MMAGTrainConfig
from magjax.train.state import LOSS_WEIGHT
from magjax.train.vae_task import MTAVAETask
from magjax.trained.model import NORM_KEYS, FeatureSpec, GestureModel, MotionCodec, fusion_inputs, per_dim


class MMAGTask:
    """Stage 2 as a ``Task`` (see the module docstring for the step): MMAG over a frozen stage-1 ``codec``'s
    normalised latents. ``gesture_model(params, ...)`` is what inference holds of it (``magjax.trained``)."""

    name = "mmag"

    def __init__(self, cfg: MMAGConfig, tcfg: MMAGTrainConfig, vae: MTAVAETask, vae_params, latent_scale,
                 word_vectors: np.ndarray | None = None, latent_shift=0.0, feature_shift=0.0, feature_scale=1.0,
                 make_fusion=Fusion):
        """``latent_scale``, ``latent_shift``: a float or [C] per token dimension; tokens are
        ``(encoder mean - shift) * scale``. ``feature_shift``, ``feature_scale``: a float or [Fl] per
        low-level audio dimension (MFCC then onset/amplitude); the fusion sees ``(features - shift) * scale``.
        ``make_fusion``: builds the audio-text block from ``cfg.fusion`` (default HGAT; see ``MMAG``)."""
        self.cfg, self.tcfg, self.vae = cfg, tcfg, vae
        self.model = MMAG(cfg, make_fusion)
        self.latent_scale = per_dim(latent_scale, cfg.token_dim, "latent_scale")
        self.latent_shift = per_dim(latent_shift, cfg.token_dim, "latent_shift")
        self.feature_shift = per_dim(feature_shift, cfg.fusion.low_dim, "feature_shift")
        self.feature_scale = per_dim(feature_scale, cfg.fusion.low_dim, "feature_scale")
        self.codec = MotionCodec(vae.cfg, vae_params, self.latent_shift, self.latent_scale)  # what inference holds of stage 1
        # the frozen inputs of the train step: arguments, not constants of the compiled program, so that runs
        # of one configuration on other data (other VAE weights, other feature statistics) share one program
        self.frozen = {"vae": vae_params, "norm": {k: getattr(self, k) for k in NORM_KEYS}}
        self.word_vectors = word_vectors
        self.diffusion = Diffusion.create(tcfg.diffusion_steps, tcfg.schedule, learn_sigma=cfg.diffloss.learn_sigma)
        f = cfg.fusion
        self.fields = tuple(vae.cfg.specs) + ("mfcc", "onset_amp") + (("hubert",) if f.hubert_dim else ()) + \
            (("word_ids",) if f.text else ())

    def with_compute_dtype(self, dtype) -> MMAGTask:
        """This task with the trained model (fusion, transformer, diffusion head) computing in ``dtype``;
        params, the frozen stage-1 encoders (the token targets), the diffusion schedule and the loss stay
        float32."""
        task = copy.copy(self)
        task.model = self.model.clone(dtype=dtype)
        return task

    # ------------------------------------------------------------------------------ inputs
    def latents(self, vae_params, batch, norm=None):
        """[B, L, parts * Z] normalised latent means of the frozen encoders (``to_tokens``)."""
        parts = {p: batch[p] for p in self.vae.cfg.parts}
        e = self.vae.model.apply({"params": vae_params}, parts, method=MTAVAE.encode)
        return self.to_tokens(jax.lax.stop_gradient(e.reshape(e.shape[0], e.shape[1], -1)), norm)

    def _norm(self, norm):
        return self.frozen["norm"] if norm is None else norm

    def to_tokens(self, latents, norm=None):
        """Encoder means [..., C] -> stage-2 tokens [..., C] (``MotionCodec.to_tokens``). ``norm``: the
        normalisation (``frozen["norm"]``, e.g. traced inside a jitted step); default this task's."""
        return self.codec.to_tokens(latents, self._norm(norm))

    def from_tokens(self, tokens, norm=None):
        """Stage-2 tokens [..., C] -> decoder latents [..., C] (inverse of ``to_tokens``)."""
        return self.codec.from_tokens(tokens, self._norm(norm))

    def gesture_model(self, params, manifest: dict | None = None, vocab=None, workdir: str | None = None) -> GestureModel:
        """The trained model this task gives with ``params`` (stage-2 EMA params), over a feature cache's
        ``manifest`` (its features and speakers) and ``vocab`` (the text branch's; None without one). Without
        a manifest (a model made in code: parity checks, benchmarks) the features are ``cfg.fusion``'s
        widths without HuBERT provenance and the speakers are numbered 0 .. num_speakers - 1."""
        vocab = vocab if self.cfg.fusion.text else None
        if manifest is None:
            features = FeatureSpec(self.cfg.fusion.low_dim - ONSET_AMP_DIM, self.feature_shift, self.feature_scale, None, vocab)
            n = self.cfg.num_speakers
            speakers = SpeakerSet(tuple(Speaker(i, str(i), i) for i in range(n)), n)
        else:
            features = FeatureSpec.from_manifest(manifest, vocab, self.feature_shift, self.feature_scale)
            speakers = SpeakerSet.from_json(manifest["speakers"])
        return GestureModel(self.cfg, params, self.codec, features, speakers, self.tcfg.seed_frames,
                            self.tcfg.diffusion_steps, self.tcfg.schedule, workdir, self.model)

    def audio_text(self, batch, norm=None):
        """The fusion block's inputs from a batch (or a generation window): ``low`` [B, T, Fl] (MFCC and
        onset/amplitude, standardised by ``feature_shift`` / ``feature_scale``), HuBERT [B, T, Fh] or None,
        word ids [B, T] or None."""
        return fusion_inputs(batch, self._norm(norm))

    # ------------------------------------------------------------------------------ task API
    def example_batch(self) -> dict:
        """Zeros shaped like one training batch of one window (parts, features, speaker): what
        ``init_params`` needs for shapes."""
        b, l, f = 1, self.cfg.length, self.cfg.fusion
        batch = {p.name: np.zeros((b, l, p.dim), np.float32) for p in self.vae.cfg.specs}
        batch["mfcc"] = np.zeros((b, l, f.low_dim - ONSET_AMP_DIM), np.float32)
        batch["onset_amp"] = np.zeros((b, l, ONSET_AMP_DIM), np.float32)
        if f.hubert_dim:
            batch["hubert"] = np.zeros((b, l, f.hubert_dim), np.float32)
        if f.text:
            batch["word_ids"] = np.zeros((b, l), np.int32)
        batch["speaker"] = np.zeros((b,), np.int32)
        return batch

    def init_params(self, key, batch):
        """The MMAG params from a batch's shapes, the word embedding set to the cache's word vectors when the text
        branch has them."""
        params = init_params(self.model, key, np.shape(batch[self.vae.cfg.parts[0]])[0])
        if self.word_vectors is not None and self.cfg.fusion.text:
            params = dict(params)
            fusion = dict(params["fusion"])
            fusion["word_embed"] = {"embedding": jnp.asarray(self.word_vectors, jnp.float32)}
            params["fusion"] = fusion
        return params

    def draws_of_shape(self, key, b: int, l: int) -> dict:
        """The step's randomness, drawn from ``key``: ``mask`` [B, L] bool (True = hidden), ``drop`` [B] bool
        (condition dropped), ``text_drop`` [B] bool (words replaced by PAD), ``t`` [B*L*mul] (int diffusion
        steps; a flow head's path times, uniform in [0, 1); a MeanFlow head's with ``r`` [B*L*mul] <= t, the
        interval's start, ``flow.meanflow_times``) and ``noise`` [B*L*mul, C] for the repeated token rows."""
        k_mask, k_drop, k_t, k_noise = jax.random.split(key, 4)
        k_text = jax.random.fold_in(key, 4)  # folded in: the other draws do not depend on text_drop
        n = b * l * self.tcfg.diffusion_mul
        out = {"mask": training_mask(k_mask, b, l, self.tcfg.seed_frames, self.tcfg.mask_schedule, self.tcfg.mask_min),
               "drop": jax.random.uniform(k_drop, (b,)) < self.tcfg.cond_drop,
               "text_drop": jax.random.uniform(k_text, (b,)) < self.tcfg.text_drop,
               "noise": jax.random.normal(k_noise, (n, self.cfg.token_dim))}
        process = self.cfg.diffloss.process
        if process == "meanflow":
            out["t"], out["r"] = flow.meanflow_times(k_t, n)
        else:
            out["t"] = jax.random.uniform(k_t, (n,)) if process == "flow" else jax.random.randint(k_t, (n,), 0, self.diffusion.num_steps)
        if self.tcfg.span_prob > 0:  # some windows hide one contiguous span instead
            k_rows, k_span = jax.random.split(jax.random.fold_in(key, 6))
            span = span_mask(k_span, b, l, self.tcfg.seed_frames)
            out["mask"] = jnp.where((jax.random.uniform(k_rows, (b,)) < self.tcfg.span_prob)[:, None], span, out["mask"])
        if self.cfg.part_hints:  # some windows' hidden tokens get a random proper subset of the parts given
            k_rows, k_set = jax.random.split(jax.random.fold_in(key, 5))
            p = len(self.vae.cfg.parts)
            subset = jax.random.randint(k_set, (b,), 1, 2 ** p - 1)  # not none, not all
            bits = (subset[:, None] >> jnp.arange(p)[None]) & 1
            out["given"] = (jax.random.uniform(k_rows, (b,)) < self.tcfg.part_hint_prob)[:, None] & (bits == 1)  # [B, P]
        return out

    def draws(self, key, batch) -> dict:
        """``draws_of_shape`` for a batch (every leaf leads with its rows: what gradient accumulation splits)."""
        b, l = batch[self.vae.cfg.parts[0]].shape[:2]
        return self.draws_of_shape(key, b, l // self.vae.cfg.vae.stride)

    def loss(self, params, frozen, batch, key):
        """(loss, metrics) of ``batch`` with the step's masks, condition drops, times and noise drawn from ``key``."""
        return self.loss_given(params, frozen, batch, self.draws(key, batch))

    def loss_given(self, params, frozen, batch, draws: dict):
        """The loss with the randomness given (``draws``, as ``self.draws`` makes it): what the torch
        reference is fed in the train-step parity check."""
        x = self.latents(frozen["vae"], batch, frozen["norm"])
        b, l, c = x.shape
        mask, drop, t, noise = draws["mask"], draws["drop"], draws["t"], draws["noise"]
        apply = lambda *a, **k: self.model.apply({"params": params}, *a, **k)
        low, hubert, words = self.audio_text(batch, frozen["norm"])
        if words is not None:
            words = jnp.where(draws["text_drop"][:, None], PAD, words)
        cond = apply(low, hubert, words, method=MMAG.condition)
        given = None if "given" not in draws else jnp.broadcast_to(draws["given"][:, None, :], (b, l, draws["given"].shape[-1]))
        z = apply(x, mask, cond, batch["speaker"], drop, given=given)
        mul = self.tcfg.diffusion_mul
        rows = lambda a: jnp.repeat(a.reshape(b * l, -1), mul, axis=0)
        x0, zr, m = rows(x), rows(z), rows(mask.astype(jnp.float32))[:, 0]
        process, extra = self.cfg.diffloss.process, {}
        if process == "flow":  # the velocity of the straight path at time t
            out = apply(flow.interpolate(x0, t, noise), flow.network_time(t), zr, method=MMAG.denoise)
            per_row = flow.velocity_loss(out, x0, noise)
        elif process == "meanflow":  # the average velocity over [r, t], its total derivative along the path by jvp
            r = draws["r"]
            scale = flow.MEANFLOW_TIME_SCALE
            u_of = lambda xt, tt, rr: apply(xt, flow.network_time(tt, scale), zr, flow.network_time(tt - rr, scale), method=MMAG.denoise)
            u, du_dt = jax.jvp(u_of, (flow.interpolate(x0, t, noise), t, r), (noise - x0, jnp.ones_like(t), jnp.zeros_like(r)))
            err = flow.meanflow_error(u, du_dt, x0, noise, t, r)
            per_row = flow.adaptive_weighted(err)
            extra["velocity_mse"] = jnp.sum(err * m) / jnp.maximum(jnp.sum(m), 1.0) / c  # unweighted: what falls
        else:
            out = apply(self.diffusion.q_sample(x0, t, noise), self.diffusion.model_timesteps(t), zr, method=MMAG.denoise)
            per_row = self.diffusion.training_loss(out, x0, t, noise)
        loss = jnp.sum(per_row * m) / jnp.maximum(jnp.sum(m), 1.0)
        return loss, {"diffusion": loss, **extra, "mask_rate": jnp.mean(mask[:, self.tcfg.seed_frames:].astype(jnp.float32)),
                      LOSS_WEIGHT: jnp.sum(m)}


def estimate_latent_norm(vae: MTAVAETask, vae_params, cache: FeatureCache, kind: str = "dim", windows: int = 256):
    """(shift, scale) [C] of the frozen encoders' latent means over the first ``windows`` training
    windows. ``kind="dim"``: per-dimension mean and 1 / std (std floored at 1e-3 of the mean std, so that
    a dead dimension is not blown up); ``"scalar"``: shift 0 and MAR's one constant 1 / std."""

    src = WindowSource(cache, "train", vae.cfg.specs)
    batch = src.read(np.arange(min(windows, len(src))))
    parts = {p: jnp.asarray(batch[p]) for p in vae.cfg.parts}
    e = jax.jit(lambda p, x: vae.model.apply({"params": p}, x, method=MTAVAE.encode))(vae_params, parts)
    e = np.asarray(e, np.float64).reshape(-1, e.shape[2] * e.shape[3])
    if kind == "scalar":
        return np.zeros(e.shape[1], np.float32), np.full(e.shape[1], 1.0 / max(float(e.std()), 1e-6), np.float32)
    if kind != "dim":
        raise ValueError(f"unknown latent_norm {kind!r} (dim, scalar)")
    std = e.std(0)
    std = np.maximum(std, max(1e-3 * float(std.mean()), 1e-8))
    return e.mean(0).astype(np.float32), (1.0 / std).astype(np.float32)


def estimate_feature_norm(cache: FeatureCache, kind: str = "dim", max_frames: int = 200_000):
    """(shift, scale) [Fl] of the low-level audio features (MFCC then onset/amplitude) over the training
    split's frames (evenly subsampled to ``max_frames``). ``kind="dim"``: per-dimension mean and 1 / std
    (std floored at 1e-3, in the features' own units, so that a dimension constant in training is not
    blown up at generation); ``"none"``: 0 and 1 (the raw features)."""
    if kind not in ("dim", "none"):
        raise ValueError(f"unknown feature_norm {kind!r} (dim, none)")
    maps = [cache.array("train", name) for name in ("mfcc", "onset_amp")]  # memory maps: read only the sampled frames
    width = sum(int(np.prod(a.shape[1:])) for a in maps)
    if kind == "none":
        return np.zeros(width, np.float32), np.ones(width, np.float32)
    step = max(1, len(maps[0]) // max_frames)
    x = np.concatenate([np.asarray(a[::step], np.float64).reshape(-(-len(a) // step), -1) for a in maps], axis=1)
    return x.mean(0).astype(np.float32), (1.0 / np.maximum(x.std(0), 1e-3)).astype(np.float32)


def build_task(cfg, cache: FeatureCache, vae_task: MTAVAETask, vae_params, vae_path: str, latent_scale=None, latent_shift=None,
               feature_shift=None, feature_scale=None):
    """The stage-2 task for a config and a cache, on a frozen stage-1 run (its task, EMA params and
    workdir ``vae_path``, recorded); returns (task, effective settings to record in checkpoints).
    ``latent_scale``/``latent_shift`` (floats or [C] lists, as recorded in a checkpoint) skip estimating the
    latent normalisation, ``feature_shift`` / ``feature_scale`` (floats or [Fl]) that of the audio features."""
    fusion_cfg = cfg.model.fusion.to_dict() if hasattr(cfg.model.fusion, "to_dict") else dict(cfg.model.fusion)
    fusion_cfg.setdefault("positions", "none")  # checkpoints written before fusion positions existed
    fusion = to_dataclass(FusionConfig, fusion_cfg)
    need = ["mfcc", "onset_amp"] + (["hubert"] if cfg.use_hubert else []) + (["word_ids"] if fusion.text else [])
    cache.require(need + list(vae_task.cfg.specs), "train")
    word_vectors = None
    if fusion.text:
        vocab = len(cache.vocab())
        if "word_vectors" in cache.manifest:
            word_vectors = cache.word_vectors()
        fusion = dc.replace(fusion, vocab_size=vocab, text_dim=word_vectors.shape[1] if word_vectors is not None else fusion.text_dim)
    fusion = dc.replace(fusion, low_dim=cache.features["mfcc"]["shape"][0] + cache.features["onset_amp"]["shape"][0],
                        hubert_dim=cache.features["hubert"]["shape"][0] if cfg.use_hubert else 0)
    mcfg = dc.replace(to_dataclass(MMAGConfig, cfg.model), token_dim=len(vae_task.cfg.parts) * vae_task.cfg.vae.code_dim,
                      n_parts=len(vae_task.cfg.parts),
                      length=cache.window // vae_task.cfg.vae.stride,
                      num_speakers=int(cache.manifest["speakers"]["num_speakers"]), fusion=fusion)
    if mcfg.diffloss.width <= mcfg.token_dim:
        raise ConfigError(f"the diffusion head's width {mcfg.diffloss.width} must exceed the token's {mcfg.token_dim} channels "
                          f"({mcfg.n_parts} parts x {vae_task.cfg.vae.code_dim}): a head no wider than its token does not learn to denoise "
                          f"it "
                          "(the tiny head 64 wide on four parts' 64 channels samples far outside the latents); add face to "
                          "configs/mag_beat2.py's variant (the tiny head 128 wide) or set --config.model.diffloss.width")
    tcfg = to_dataclass(MMAGTrainConfig, cfg.stage2)
    if latent_scale is None:
        latent_shift, latent_scale = estimate_latent_norm(vae_task, vae_params, cache, tcfg.latent_norm)
    if feature_scale is None:
        feature_shift, feature_scale = estimate_feature_norm(cache, tcfg.feature_norm)
    task = MMAGTask(mcfg, tcfg, vae_task, vae_params, latent_scale, word_vectors,
                    latent_shift=0.0 if latent_shift is None else latent_shift,
                    feature_shift=0.0 if feature_shift is None else feature_shift, feature_scale=feature_scale)
    effective = {"model": dc.asdict(mcfg), "stage2": dc.asdict(task.tcfg), "latent_scale": task.latent_scale.tolist(),
                 "latent_shift": task.latent_shift.tolist(), "feature_shift": task.feature_shift.tolist(),
                 "feature_scale": task.feature_scale.tolist(),
                 "vae": os.path.abspath(vae_path), "word_vectors": word_vectors is not None,
                 # what inference reads of the cache, kept with the run (magjax.trained.load_model needs no cache)
                 "features": {"mfcc_dim": int(cache.features["mfcc"]["shape"][0]),
                              "hubert": cache.features["hubert"].get("provenance") if cfg.use_hubert else None},
                 "speakers": cache.manifest["speakers"], "vocab": list(cache.vocab().words) if fusion.text else None}
    return task, json.loads(json.dumps(effective, default=lambda o: np.asarray(o).tolist()))
