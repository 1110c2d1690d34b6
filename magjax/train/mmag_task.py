"""Stage 2 as a training task: MMAG over the frozen stage-1 encoders' latents, with the diffusion loss.

Per step (all randomness from the step key): encode the window's three parts with the frozen VAE
(latent means, scaled to unit std by ``latent_scale``), draw a MAR mask over the non-seed frames and
condition dropout, run the fusion block and the transformer, repeat every token ``diffusion_mul`` times
with independent (t, noise), and average the diffusion loss over the hidden tokens (paper eq. 5; MAR's
hybrid loss when the head learns its variance).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from magjax.data.cache import FeatureCache
from magjax.diffusion import Diffusion
from magjax.masking import training_mask
from magjax.models.mar import MMAG, MMAGConfig
from magjax.models.motion_vae import MTAVAE
from magjax.train.vae_task import MTAVAETask


@dataclasses.dataclass(frozen=True)
class MMAGTrainConfig:
    """Attributes:
      diffusion_steps, schedule: the training diffusion (MAR: 1000, cosine).
      diffusion_mul: repeats of each token row with independent t and noise (MAR: 4).
      cond_drop: probability of dropping speaker and audio-text conditioning (CFG; MAR: 0.1).
      seed_frames: leading frames that stay visible (the long-form protocol's 4).
      mask_schedule: "truncnorm" (MAR, rates in [mask_min, 1]) or "cosine" (MaskGIT).
    """

    diffusion_steps: int = 1000
    schedule: str = "cosine"
    diffusion_mul: int = 4
    cond_drop: float = 0.1
    seed_frames: int = 4
    mask_schedule: str = "truncnorm"
    mask_min: float = 0.7


class MMAGTask:
    name = "mmag"

    def __init__(self, cfg: MMAGConfig, tcfg: MMAGTrainConfig, vae: MTAVAETask, vae_params, latent_scale: float,
                 word_vectors: np.ndarray | None = None):
        self.cfg, self.tcfg, self.vae = cfg, tcfg, vae
        self.model = MMAG(cfg)
        self.frozen = {"vae": vae_params}
        self.latent_scale = float(latent_scale)
        self.word_vectors = word_vectors
        self.diffusion = Diffusion.create(tcfg.diffusion_steps, tcfg.schedule, learn_sigma=cfg.diffloss.learn_sigma)
        f = cfg.fusion
        self.fields = tuple(vae.cfg.parts) + ("mfcc", "onset_amp") + (("hubert",) if f.hubert_dim else ()) + \
            (("word_ids",) if f.text else ())

    # ------------------------------------------------------------------------------ inputs
    def latents(self, vae_params, batch):
        """[B, L, parts * Z] scaled latent means of the frozen encoders."""
        parts = {p: batch[p] for p in self.vae.cfg.parts}
        e = self.vae.model.apply({"params": vae_params}, parts, method=MTAVAE.encode)
        return jax.lax.stop_gradient(e.reshape(e.shape[0], e.shape[1], -1)) * self.latent_scale

    def audio_text(self, batch):
        low = jnp.concatenate([batch["mfcc"], batch["onset_amp"]], axis=-1)
        return low, batch.get("hubert"), batch.get("word_ids")

    # ------------------------------------------------------------------------------ task API
    def init_params(self, key, batch):
        batch = {k: jnp.asarray(v) for k, v in batch.items()}
        b, l = batch[self.vae.cfg.parts[0]].shape[:2]
        tokens = jnp.zeros((b, l, self.cfg.token_dim))
        low, hub, words = self.audio_text(batch)
        params = self.model.init(key, tokens, jnp.zeros((b, l), bool), low, hub, words, batch["speaker"],
                                 jnp.zeros((b,), bool), method=MMAG.init_all)["params"]
        if self.word_vectors is not None and self.cfg.fusion.text:
            params = dict(params)
            fusion = dict(params["fusion"])
            fusion["word_embed"] = {"embedding": jnp.asarray(self.word_vectors, jnp.float32)}
            params["fusion"] = fusion
        return params

    def draws(self, key, b: int, l: int) -> dict:
        """The step's randomness, drawn from ``key``: ``mask`` [B, L] bool (True = hidden), ``drop`` [B] bool
        (condition dropped), ``t`` [B*L*mul] int and ``noise`` [B*L*mul, C] for the repeated token rows."""
        k_mask, k_drop, k_t, k_noise = jax.random.split(key, 4)
        n = b * l * self.tcfg.diffusion_mul
        return {"mask": training_mask(k_mask, b, l, self.tcfg.seed_frames, self.tcfg.mask_schedule, self.tcfg.mask_min),
                "drop": jax.random.uniform(k_drop, (b,)) < self.tcfg.cond_drop,
                "t": jax.random.randint(k_t, (n,), 0, self.diffusion.num_steps),
                "noise": jax.random.normal(k_noise, (n, self.cfg.token_dim))}

    def loss(self, params, frozen, batch, key):
        b, l = batch[self.vae.cfg.parts[0]].shape[:2]
        return self.loss_with_draws(params, frozen, batch, self.draws(key, b, l // self.vae.cfg.vae.stride))

    def loss_with_draws(self, params, frozen, batch, draws: dict):
        """The loss with the randomness given (``draws``, as ``self.draws`` makes it): what the torch
        reference is fed in the train-step parity check."""
        x = self.latents(frozen["vae"], batch)
        b, l, c = x.shape
        mask, drop, t, noise = draws["mask"], draws["drop"], draws["t"], draws["noise"]
        apply = lambda *a, **k: self.model.apply({"params": params}, *a, **k)
        cond = apply(*self.audio_text(batch), method=MMAG.condition)
        z = apply(x, mask, cond, batch["speaker"], drop)
        mul = self.tcfg.diffusion_mul
        rows = lambda a: jnp.repeat(a.reshape(b * l, -1), mul, axis=0)
        x0, zr, m = rows(x), rows(z), rows(mask.astype(jnp.float32))[:, 0]
        out = apply(self.diffusion.q_sample(x0, t, noise), self.diffusion.model_timesteps(t), zr, method=MMAG.denoise)
        per_row = self.diffusion.training_loss(out, x0, t, noise)
        loss = jnp.sum(per_row * m) / jnp.maximum(jnp.sum(m), 1.0)
        return loss, {"diffusion": loss, "mask_rate": jnp.mean(mask[:, self.tcfg.seed_frames:].astype(jnp.float32))}


def estimate_latent_scale(vae: MTAVAETask, vae_params, cache: FeatureCache, windows: int = 256) -> float:
    """1 / std of the frozen encoders' latent means over the first ``windows`` training windows (MAR scales
    its VAE latents to unit std the same way, by a constant)."""
    from magjax.data.loader import WindowSource

    src = WindowSource(cache, "train", tuple(vae.cfg.parts))
    batch = src.read(np.arange(min(windows, len(src))))
    parts = {p: jnp.asarray(batch[p]) for p in vae.cfg.parts}
    e = jax.jit(lambda p, x: vae.model.apply({"params": p}, x, method=MTAVAE.encode))(vae_params, parts)
    return float(1.0 / max(float(jnp.std(e)), 1e-6))


def build_task(cfg, cache: FeatureCache, vae_path: str, latent_scale: float | None = None):
    """The stage-2 task for a config and a cache, on the frozen stage-1 run ``vae_path``; returns
    (task, effective settings to record in checkpoints)."""
    import dataclasses as dc
    import json
    import os

    from magjax.config import to_dataclass
    from magjax.models.fusion import FusionConfig
    from magjax.train.vae_task import load_stage1

    vae_task, vae_params, _ = load_stage1(vae_path)
    fusion = to_dataclass(FusionConfig, cfg.model.fusion)
    need = ["mfcc", "onset_amp"] + (["hubert"] if cfg.use_hubert else []) + (["word_ids"] if fusion.text else [])
    cache.require(need + list(vae_task.cfg.parts), "train")
    word_vectors = None
    if fusion.text:
        vocab = len(cache.vocab())
        if "word_vectors" in cache.manifest:
            word_vectors = cache.word_vectors()
        fusion = dc.replace(fusion, vocab_size=vocab, text_dim=word_vectors.shape[1] if word_vectors is not None else fusion.text_dim)
    fusion = dc.replace(fusion, low_dim=cache.features["mfcc"]["shape"][0] + cache.features["onset_amp"]["shape"][0],
                        hubert_dim=cache.features["hubert"]["shape"][0] if cfg.use_hubert else 0)
    mcfg = dc.replace(to_dataclass(MMAGConfig, cfg.model), token_dim=len(vae_task.cfg.parts) * vae_task.cfg.vae.code_dim,
                      length=cache.window // vae_task.cfg.vae.stride,
                      num_speakers=int(cache.manifest["speakers"]["num_speakers"]), fusion=fusion)
    scale = estimate_latent_scale(vae_task, vae_params, cache) if latent_scale is None else latent_scale
    task = MMAGTask(mcfg, to_dataclass(MMAGTrainConfig, cfg.stage2), vae_task, vae_params, scale, word_vectors)
    effective = {"model": dc.asdict(mcfg), "stage2": dc.asdict(task.tcfg), "latent_scale": scale,
                 "vae": os.path.abspath(vae_path), "word_vectors": word_vectors is not None}
    return task, json.loads(json.dumps(effective, default=lambda o: np.asarray(o).tolist()))
