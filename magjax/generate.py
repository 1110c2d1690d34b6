"""Long-form generation: speech audio (+ optional words) -> BEAT2-format SMPL-X motion.

The path: audio -> per-frame features (the cache's extractors, same settings) -> windows of L frames with
``n_seed`` frames carried over (hop L - n_seed; the first window is seeded by given motion or a rest
pose; the last partial window is generated too) -> the jitted window sampler -> latent tokens of every
frame -> the frozen stage-1 decoders over the whole sequence -> per-part rot6d -> axis-angle poses.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np

from magjax.body.parts import PART_DIMS, merge_parts, split_parts
from magjax.data.beat2 import Motion
from magjax.errors import ModelFileError
from magjax.geometry import rot6d_to_axis_angle
from magjax.models.motion_vae import MTAVAE
from magjax.sampling import SamplerConfig, make_window_sampler


@dataclasses.dataclass
class Generator:
    """A trained MMAG run ready to sample: ``Generator.load(workdir)``."""

    task: object
    params: object
    cache_manifest: dict
    vocab: object | None
    hubert: object | None
    samplers: dict = dataclasses.field(default_factory=dict)  # compiled window samplers by (settings, seeds)

    @classmethod
    def load(cls, workdir: str, *, hubert_model: str | None = None, hubert_backend: str = "flax") -> "Generator":
        """``hubert_model`` replaces the HuBERT directory recorded in the cache (same weights required:
        checked by hash); ``hubert_backend`` is ``flax`` (no torch) or ``torch``."""
        from magjax.train.mmag_task import build_task
        from magjax.config import to_dataclass
        from magjax.data.cache import FeatureCache
        from magjax.train.checkpoint import find_checkpoints
        from magjax.train.optim import OptimConfig, make_optimizer
        from magjax.train.state import TrainState
        import ml_collections

        ck = find_checkpoints(workdir)
        meta = ck.read_meta()
        if meta.get("task") != "mmag":
            raise ModelFileError(f"{workdir}: a {meta.get('task')!r} checkpoint; generation needs a stage-2 (magjax train mmag) workdir")
        cfg = ml_collections.ConfigDict(meta["config"]["config"])
        eff = meta["config"]["effective"]
        cache = FeatureCache(meta["cache"])
        task, _ = build_task(cfg, cache, eff["vae"], latent_scale=eff["latent_scale"])
        sample = _dummy_batch(task)
        tx = make_optimizer(to_dataclass(OptimConfig, cfg.optim))
        abstract = jax.eval_shape(lambda k: TrainState.create(task.init_params(k, sample), tx), jax.random.key(0))
        state, _ = ck.restore(abstract)
        ck.close()
        vocab = cache.vocab() if task.cfg.fusion.text else None
        hubert = None
        if task.cfg.fusion.hubert_dim:
            from magjax.features.hubert import HubertFeatures

            from magjax.features.provenance import hash_weights

            prov = cache.features["hubert"]["provenance"]
            path = hubert_model or prov["model_path"]
            if not os.path.isdir(path):
                raise ModelFileError(f"the HuBERT checkpoint the cache was prepared with is not at {path}; pass it with --hubert-model DIR")
            if hash_weights(path) != prov["weights_sha256"]:
                raise ModelFileError(f"{path}: not the HuBERT weights the cache was prepared with (sha256 {prov['weights_sha256'][:12]}...); "
                                     "pass that checkpoint with --hubert-model")
            hubert = HubertFeatures(path, prov["layer"], backend=hubert_backend,
                                    chunk_seconds=prov.get("chunk_seconds", 30.0), context_seconds=prov.get("context_seconds", 1.0))
        return cls(task, state.ema_params, cache.manifest, vocab, hubert)

    # ------------------------------------------------------------------ features of a whole file
    def features(self, audio: np.ndarray, n_frames: int, words=None) -> dict:
        from magjax.features import audio as afeat
        from magjax.features.text import word_ids_per_frame

        mfcc_dim = self.cache_manifest["features"]["mfcc"]["shape"][0]
        out = {"mfcc": afeat.mfcc(audio, 16000, n_frames, n_mfcc=mfcc_dim), "onset_amp": afeat.onset_amplitude(audio, 16000, n_frames)}
        if self.hubert is not None:
            out["hubert"] = self.hubert(audio, n_frames)
        if self.vocab is not None:
            out["word_ids"] = word_ids_per_frame(words, n_frames, self.vocab)
        return out

    def motion_parts(self, motion: Motion) -> dict:
        """Part vectors [1, T, P] of a BEAT2 motion (foot contact on the built-in skeleton)."""
        from magjax.body import default_body_model, motion_to_parts

        parts = motion_to_parts(default_body_model(), motion.poses, motion.trans, motion.betas)
        return {k: v[None] for k, v in parts.items()}

    def rest_tokens(self, length: int) -> np.ndarray:
        """Latent tokens of a rest pose (identity rotations, zero translation, feet on the ground)."""
        rot6d = np.tile(np.asarray([1, 0, 0, 0, 1, 0], np.float32), (1, length, 55, 1))
        parts = split_parts(rot6d, np.zeros((1, length, 3), np.float32), np.ones((1, length, 4), np.float32))
        return np.asarray(self.encode(parts))[0]

    def encode(self, parts) -> jnp.ndarray:
        vae = self.task.vae
        e = vae.model.apply({"params": self.task.frozen["vae"]}, {p: jnp.asarray(parts[p]) for p in vae.cfg.parts},
                            method=MTAVAE.encode)
        return e.reshape(e.shape[0], e.shape[1], -1) * self.task.latent_scale

    def decode(self, tokens: np.ndarray) -> dict:
        vae = self.task.vae
        z = jnp.asarray(tokens)[None] / self.task.latent_scale
        z = z.reshape(1, z.shape[1], len(vae.cfg.parts), -1)
        return {p: np.asarray(v[0]) for p, v in vae.model.apply({"params": self.task.frozen["vae"]}, z, method=MTAVAE.decode).items()}

    def decode_chunked(self, tokens: np.ndarray, chunk: int = 2048, context: int = 64) -> dict:
        """``decode`` in chunks of ``chunk`` frames with ``context`` frames either side, keeping each chunk's
        centre: equal to decoding the whole sequence (the decoders' receptive field is a few frames, far
        below ``context``) with memory bounded by the chunk, not the file."""
        n = len(tokens)
        if n <= chunk + 2 * context:
            return self.decode(tokens)
        out: dict = {}
        for start in range(0, n, chunk):
            a, b = max(0, start - context), min(n, start + chunk + context)
            part = self.decode(tokens[a:b])
            for k, v in part.items():
                out.setdefault(k, []).append(v[start - a : start - a + min(chunk, n - start)])
        return {k: np.concatenate(v) for k, v in out.items()}

    # ------------------------------------------------------------------ long form
    def generate(self, audio: np.ndarray, *, speaker: int, words=None, seed: int = 0, sampler: SamplerConfig = SamplerConfig(),
                 seed_parts: dict | None = None, progress: bool = False) -> Motion:
        """Motion for ``audio`` (16 kHz mono): ``floor(duration * 30)`` frames, BEAT2 layout."""
        from tqdm import tqdm

        task = self.task
        L, n_seed = task.cfg.length, task.tcfg.seed_frames
        n = int(len(audio) / 16000 * 30)
        if n < 1:
            raise ModelFileError("audio shorter than one motion frame")
        feats = self.features(audio, n, words)
        hop = L - n_seed
        n_windows = max(1, int(np.ceil((n - n_seed) / hop))) if n > L else 1
        pad = n_seed + n_windows * hop - n
        padded = {k: np.concatenate([v, np.repeat(v[-1:], max(pad, 0), axis=0)]) for k, v in feats.items()}
        if (sampler, n_seed) not in self.samplers:
            self.samplers[(sampler, n_seed)] = make_window_sampler(task, sampler, n_seed)
        sample = self.samplers[(sampler, n_seed)]
        seed_tokens = np.zeros((L, task.cfg.token_dim), np.float32)
        seed_tokens[:n_seed] = (np.asarray(self.encode(seed_parts))[0, -n_seed:] if seed_parts is not None
                                else self.rest_tokens(L)[:n_seed])
        key = jax.random.key(seed)
        out_tokens = []
        for w in tqdm(range(n_windows), desc="generate", unit="window", disable=not progress):
            s = w * hop
            window = {k: v[s : s + L][None] for k, v in padded.items()}
            low = jnp.concatenate([window["mfcc"], window["onset_amp"]], axis=-1)
            tokens = sample(self.params, low, window.get("hubert"), window.get("word_ids"), jnp.asarray([speaker], jnp.int32),
                            jnp.asarray(seed_tokens)[None], jax.random.fold_in(key, w))
            tokens = np.asarray(tokens[0])
            out_tokens.append(tokens if w == 0 else tokens[n_seed:])
            seed_tokens = np.zeros_like(seed_tokens)
            seed_tokens[:n_seed] = tokens[-n_seed:]
        latents = np.concatenate(out_tokens)[:n]
        parts = self.decode_chunked(latents)
        rot6d, trans, _ = merge_parts({p: jnp.asarray(v) for p, v in parts.items()})
        poses = np.asarray(rot6d_to_axis_angle(rot6d)).reshape(n, 165).astype(np.float32)
        return Motion(poses, np.asarray(trans, np.float32), np.zeros(300, np.float32), np.zeros((n, 100), np.float32), 30)


def _dummy_batch(task) -> dict:
    b, l = 1, task.cfg.length
    batch = {p: np.zeros((b, l, PART_DIMS[p]), np.float32) for p in task.vae.cfg.parts}
    f = task.cfg.fusion
    batch["mfcc"] = np.zeros((b, l, f.low_dim - 2), np.float32)
    batch["onset_amp"] = np.zeros((b, l, 2), np.float32)
    if f.hubert_dim:
        batch["hubert"] = np.zeros((b, l, f.hubert_dim), np.float32)
    if f.text:
        batch["word_ids"] = np.zeros((b, l), np.int32)
    batch["speaker"] = np.zeros((b,), np.int32)
    return batch
