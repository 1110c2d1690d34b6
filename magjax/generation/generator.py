"""Long-form generation: speech audio (+ optional words) -> BEAT2-format SMPL-X motion.

The path: audio -> per-frame features (the cache's extractors, same settings) -> windows of L frames with
``n_seed`` frames carried over (hop L - n_seed; the first window is seeded by given motion or a rest
pose; the last partial window is generated too) -> the jitted window sampler -> latent tokens of every
frame -> the frozen stage-1 decoders over the whole sequence (in fixed windows of tokens, padded and
masked: one compiled program for every length) -> per-part rot6d -> axis-angle poses.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from magjax.body import default_body_model, motion_to_parts
from magjax.body.frames import map_frames
from magjax.body.parts import merge_parts, split_parts
from magjax.buckets import bucket_length, pad_stack
from magjax.conventions import FPS, SAMPLE_RATE
from magjax.data.beat2 import Motion
from magjax.errors import ModelFileError
from magjax.features import audio as afeat
from magjax.features.hubert import HubertFeatures
from magjax.features.provenance import hash_weights
from magjax.features.text import word_ids_per_frame
from magjax.generation.sampling import SamplerConfig, make_window_sampler
from magjax.geometry import rot6d_to_axis_angle
from magjax.models.motion_vae import MTAVAE
from magjax.train.runs import Run, load_run


@dataclasses.dataclass
class Generator:
    """A trained MMAG run ready to sample: ``Generator.load(workdir)``."""

    task: object
    params: object
    cache_manifest: dict
    vocab: object | None
    hubert: object | None
    samplers: dict = dataclasses.field(default_factory=dict)  # compiled window samplers by (settings, seeds)
    _rest: dict = dataclasses.field(default_factory=dict)  # rest-pose tokens by length
    _jitted: dict = dataclasses.field(default_factory=dict)  # this run's jitted VAE encode / decode

    @classmethod
    def load(cls, workdir: str, *, hubert_model: str | None = None, hubert_backend: str = "flax") -> "Generator":
        """The stage-2 run in ``workdir`` (``load_run``). ``hubert_model`` replaces the HuBERT directory
        recorded in the cache (same weights required: checked by hash); ``hubert_backend`` is ``flax`` (no
        torch) or ``torch``."""
        run = load_run(workdir, "mmag", needs="generation needs a stage-2 (magjax train mmag) workdir")
        return cls.from_run(run, hubert_model=hubert_model, hubert_backend=hubert_backend)

    @classmethod
    def from_run(cls, run: Run, *, hubert_model: str | None = None, hubert_backend: str = "flax") -> "Generator":
        """A loaded stage-2 ``Run`` ready to sample (its cache gives the feature extractors' settings)."""
        task, cache = run.task, run.cache
        vocab = cache.vocab() if task.cfg.fusion.text else None
        hubert = None
        if task.cfg.fusion.hubert_dim:
            prov = cache.features["hubert"]["provenance"]
            path = hubert_model or prov["model_path"]
            if not os.path.isdir(path):
                raise ModelFileError(f"the HuBERT checkpoint the cache was prepared with is not at {path}; pass it with --hubert-model DIR")
            if hash_weights(path) != prov["weights_sha256"]:
                raise ModelFileError(f"{path}: not the HuBERT weights the cache was prepared with (sha256 {prov['weights_sha256'][:12]}...); "
                                     "pass that checkpoint with --hubert-model")
            hubert = HubertFeatures(path, prov["layer"], backend=hubert_backend,
                                    chunk_seconds=prov.get("chunk_seconds", 30.0), context_seconds=prov.get("context_seconds", 1.0))
        return cls(task, run.params, cache.manifest, vocab, hubert)

    # ------------------------------------------------------------------ features, chunk by chunk
    CHUNK_FRAMES = 1800  # 60 s of frames per feature chunk (a multiple of 3: chunk starts fall on whole samples)
    CONTEXT_FRAMES = 60  # 2 s of audio either side of a chunk (librosa's windows and HuBERT see past the edge)

    def features(self, audio: np.ndarray, n_frames: int, words=None) -> dict:
        """Per-frame features of a whole array, ``{name: [T, C]}`` (the chunks of ``feature_chunks`` joined)."""
        parts = [f for _, f in self.feature_chunks([audio], len(audio), n_frames, words)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def feature_chunks(self, blocks, n_samples: int, n_frames: int, words=None):
        """Yield ``(first frame, {name: [F, C]})`` for frames 0..n_frames-1 in order, chunk by chunk.

        ``blocks``: the 16 kHz mono audio in consecutive pieces of any size (``AudioStream.blocks()``).
        Each chunk of ``CHUNK_FRAMES`` frames is computed from its audio plus ``CONTEXT_FRAMES`` frames of
        audio either side, so only a chunk's audio is ever held: memory does not grow with the file.
        """

        mfcc_dim = self.cache_manifest["features"]["mfcc"]["shape"][0]
        ids = word_ids_per_frame(words, n_frames, self.vocab) if self.vocab is not None else None
        spf = SAMPLE_RATE / FPS  # samples per frame (chunk boundaries are multiples of 3 frames = 1600 samples)
        it = iter(blocks)
        buf, buf_start, exhausted = np.zeros(0, np.float32), 0, False
        for f0 in range(0, n_frames, self.CHUNK_FRAMES):
            f1 = min(n_frames, f0 + self.CHUNK_FRAMES)
            a_frame = max(0, f0 - self.CONTEXT_FRAMES)
            b_frame = min(n_frames, f1 + self.CONTEXT_FRAMES)
            a = int(round(a_frame * spf))
            b = n_samples if b_frame == n_frames else int(round(b_frame * spf))
            while buf_start + len(buf) < b and not exhausted:
                try:
                    buf = np.concatenate([buf, np.asarray(next(it), np.float32)])
                except StopIteration:
                    exhausted = True
            seg = buf[a - buf_start : b - buf_start]
            n_seg = b_frame - a_frame
            out = {"mfcc": afeat.mfcc(seg, SAMPLE_RATE, n_seg, n_mfcc=mfcc_dim), "onset_amp": afeat.onset_amplitude(seg, SAMPLE_RATE, n_seg)}
            if self.hubert is not None:
                out["hubert"] = self.hubert(seg, n_seg)
            keep = slice(f0 - a_frame, f1 - a_frame)
            out = {k: v[keep] for k, v in out.items()}
            if ids is not None:
                out["word_ids"] = ids[f0:f1]
            yield f0, out
            drop = int(round(max(0, f1 - self.CONTEXT_FRAMES) * spf)) - buf_start  # the next chunk's audio starts here
            buf, buf_start = buf[drop:], buf_start + drop

    def motion_parts(self, motion: Motion) -> dict:
        """Part vectors [1, T, P] of a BEAT2 motion (foot contact on the built-in skeleton)."""

        parts = motion_to_parts(default_body_model(), motion.poses, motion.trans, motion.betas)
        return {k: v[None] for k, v in parts.items()}

    def rest_tokens(self, length: int) -> np.ndarray:
        """Latent tokens of a rest pose (identity rotations, zero translation, feet on the ground)."""
        if length not in self._rest:
            self._rest[length] = self._encode_rest(length)
        return self._rest[length]

    def _encode_rest(self, length: int) -> np.ndarray:
        rot6d = np.tile(np.asarray([1, 0, 0, 0, 1, 0], np.float32), (1, length, 55, 1))
        parts = split_parts(rot6d, np.zeros((1, length, 3), np.float32), np.ones((1, length, 4), np.float32))
        return np.asarray(self.encode(parts))[0]

    def encode(self, parts) -> np.ndarray:
        """Part vectors ``{part: [B, T, P]}`` (T a multiple of the stride) -> stage-2 tokens [B, T / stride, C].

        Jitted, with T padded (masked) to a multiple of ``LENGTH_STEP`` frames: one program per bucket."""
        if "encode" not in self._jitted:
            self._jitted["encode"] = jax.jit(functools.partial(_encode, self.task))
        names = self.task.vae.cfg.parts
        b, n = np.shape(parts[names[0]])[:2]
        length = bucket_length(n, LENGTH_STEP)
        padded = {p: np.pad(np.asarray(parts[p], np.float32), ((0, 0), (0, length - n), (0, 0))) for p in names}
        mask = np.zeros((b, length), np.float32)
        mask[:, :n] = 1.0
        out = np.asarray(self._jitted["encode"](self.task.frozen, padded, mask))
        return out[:, : n // self.task.vae.cfg.vae.stride]

    def _decode_padded(self, tokens: np.ndarray, length: int) -> dict:
        """Tokens [T, C] padded (masked) to ``length`` tokens, decoded: ``{part: [T * stride, P]}``."""
        if "decode" not in self._jitted:
            self._jitted["decode"] = jax.jit(functools.partial(_decode, self.task))
        n = len(tokens)
        x, mask = pad_stack([np.asarray(tokens, np.float32)], length, 1)
        out = self._jitted["decode"](self.task.frozen, x, mask)
        return {p: np.asarray(v)[0, : n * self.task.vae.cfg.vae.stride] for p, v in out.items()}

    def decode(self, tokens: np.ndarray) -> dict:
        """Tokens [T, C] -> decoded part vectors ``{part: [T * stride, P]}`` in one call, T padded (masked) to
        a multiple of ``LENGTH_STEP`` tokens (one program per bucket); equal to decoding it unpadded."""
        return self._decode_padded(tokens, bucket_length(len(tokens), LENGTH_STEP))

    def decode_chunked(self, tokens: np.ndarray, chunk: int = 1024, context: int = 64) -> dict:
        """``decode`` in chunks of ``chunk`` tokens with ``context`` tokens either side, keeping each chunk's
        centre; every call is padded (masked) to ``chunk + 2 * context`` tokens, so sequences of any length
        share one compiled program and memory is bounded by the chunk. Equal to decoding the whole sequence
        (the decoders' receptive field is a few tokens, far below ``context``)."""
        n, window = len(tokens), chunk + 2 * context
        out: dict = {}
        for start in range(0, n, chunk):
            a, b = max(0, start - context), min(n, start + chunk + context)
            part = self._decode_padded(tokens[a:b], window)
            s = self.task.vae.cfg.vae.stride
            for k, v in part.items():
                out.setdefault(k, []).append(v[(start - a) * s : (start - a + min(chunk, n - start)) * s])
        return {k: np.concatenate(v) for k, v in out.items()}

    # ------------------------------------------------------------------ long form
    def generate(self, audio: np.ndarray, *, speaker: int, words=None, seed: int = 0, sampler: SamplerConfig = SamplerConfig(),
                 seed_parts: dict | None = None, seed_tokens: np.ndarray | None = None, n_frames: int | None = None,
                 progress: bool = False) -> Motion:
        """Motion for ``audio`` (16 kHz mono array): ``floor(duration * 30)`` frames (or ``n_frames``), BEAT2 layout."""
        return self.generate_stream([audio], len(audio), speaker=speaker, words=words, seed=seed, sampler=sampler,
                                    seed_parts=seed_parts, seed_tokens=seed_tokens, n_frames=n_frames, progress=progress)

    def generate_stream(self, blocks, n_samples: int, *, speaker: int, words=None, seed: int = 0,
                        sampler: SamplerConfig = SamplerConfig(), seed_parts: dict | None = None,
                        seed_tokens: np.ndarray | None = None, n_frames: int | None = None, progress: bool = False) -> Motion:
        """Motion for audio given as consecutive 16 kHz blocks (``AudioStream(path).blocks()``) totalling
        ``n_samples``: features are computed chunk by chunk as the windows reach them and dropped once
        used, so the working memory is bounded whatever the length; the same motion as ``generate`` on
        the joined array.

        The first window is seeded by the last ``seed_frames`` frames of ``seed_parts`` (part vectors
        ``{part: [1, T, P]}``), or by ``seed_tokens`` [seed_frames, C] given directly, or by a rest pose.
        ``n_frames``: generate this many frames (at most the audio's); default all the audio's frames."""

        task = self.task
        L, n_seed = task.cfg.length, task.tcfg.seed_frames
        n = int(n_samples / SAMPLE_RATE * FPS)
        if n_frames is not None:
            if not 1 <= n_frames <= n:
                raise ModelFileError(f"n_frames {n_frames} is outside 1..{n}, the frames the audio covers")
            n = int(n_frames)
        if n < 1:
            raise ModelFileError("audio shorter than one motion frame (1/30 s); give a longer recording")
        hop = L - n_seed
        n_windows = max(1, int(np.ceil((n - n_seed) / hop))) if n > L else 1
        if (sampler, n_seed) not in self.samplers:
            self.samplers[(sampler, n_seed)] = make_window_sampler(task, sampler, n_seed)
        sample = self.samplers[(sampler, n_seed)]
        given = seed_tokens
        seed_tokens = np.zeros((L, task.cfg.token_dim), np.float32)
        if given is not None:
            seed_tokens[:n_seed] = np.asarray(given, np.float32).reshape(n_seed, task.cfg.token_dim)
        elif seed_parts is not None:
            seed_tokens[:n_seed] = self.encode(seed_parts)[0, -n_seed:]
        else:
            seed_tokens[:n_seed] = self.rest_tokens(L)[:n_seed]
        key = jax.random.key(seed)
        chunks = self.feature_chunks(blocks, n_samples, n, words)
        held, held_start = None, 0  # features of frames held_start.. (what the next windows need)
        out_tokens = []
        for w in tqdm(range(n_windows), desc="generate", unit="window", disable=not progress):
            s = w * hop
            while held is None or (held_start + len(next(iter(held.values()))) < min(n, s + L)):
                _, feats = next(chunks)
                held = feats if held is None else {k: np.concatenate([held[k], v]) for k, v in feats.items()}
            window = {}
            for k, v in held.items():  # past the last frame, repeat it (the final partial window)
                piece = v[s - held_start : s - held_start + L]
                window[k] = np.concatenate([piece, np.repeat(piece[-1:], L - len(piece), axis=0)])[None]
            low, hubert, word_ids = task.audio_text(window)
            tokens = sample(self.params, low, hubert, word_ids, jnp.asarray([speaker], jnp.int32),
                            jnp.asarray(seed_tokens)[None], jax.random.fold_in(key, w))
            tokens = np.asarray(tokens[0])
            out_tokens.append(tokens if w == 0 else tokens[n_seed:])
            seed_tokens = np.zeros_like(seed_tokens)
            seed_tokens[:n_seed] = tokens[-n_seed:]
            nxt = (w + 1) * hop
            if nxt > held_start:
                held = {k: v[nxt - held_start:] for k, v in held.items()}
                held_start = nxt
        latents = np.concatenate(out_tokens)[:n]
        poses, trans = parts_to_poses(self.decode_chunked(latents))
        return Motion(poses, trans, np.zeros(300, np.float32), np.zeros((n, 100), np.float32), FPS)


LENGTH_STEP = 256  # encode / decode pad sequences (masked) to a multiple of this many frames / tokens


def _encode(task, frozen, parts, mask):
    vae = task.vae
    e = vae.model.apply({"params": frozen["vae"]}, parts, mask, method=MTAVAE.encode)
    return task.to_tokens(e.reshape(e.shape[0], e.shape[1], -1), frozen["norm"])


def _decode(task, frozen, tokens, mask):
    vae = task.vae
    z = task.from_tokens(tokens, frozen["norm"])
    return vae.model.apply({"params": frozen["vae"]}, z.reshape(z.shape[0], z.shape[1], len(vae.cfg.parts), -1), mask,
                           method=MTAVAE.decode)


POSE_CHUNK = 512  # frames per call of the jitted per-frame conversion (one compiled shape for any length)


@jax.jit
def _parts_to_poses_chunk(parts):
    rot6d, trans, _ = merge_parts(parts)
    return rot6d_to_axis_angle(rot6d).reshape(rot6d.shape[0], 165), trans


def parts_to_poses(parts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Decoded part vectors ``{part: [T, P]}`` -> (BEAT2 ``poses`` [T, 165] axis-angle, ``trans`` [T, 3]), in
    fixed chunks of ``POSE_CHUNK`` frames (the conversion is per frame, so padding the last chunk changes
    nothing) so that files of every length share one compiled function."""
    keys = list(parts)
    return map_frames(lambda *v: _parts_to_poses_chunk(dict(zip(keys, v))), *(parts[k] for k in keys), chunk=POSE_CHUNK)


