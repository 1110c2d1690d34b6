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

#: sequences per sampler call in ``Generator.iter_many``: on 2 CPU cores 16 rows gave the most windows per
#: second at both the tiny and the paper size (BENCHMARKS.md, "Batched generation")
BATCH_SIZE = 16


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
            out = self.chunk_features(buf[a - buf_start : b - buf_start], a_frame, b_frame, f0, f1)
            if ids is not None:
                out["word_ids"] = ids[f0:f1]
            yield f0, out
            drop = int(round(max(0, f1 - self.CONTEXT_FRAMES) * spf)) - buf_start  # the next chunk's audio starts here
            buf, buf_start = buf[drop:], buf_start + drop

    def chunk_features(self, seg: np.ndarray, a_frame: int, b_frame: int, f0: int, f1: int) -> dict:
        """Audio features ``{name: [f1 - f0, C]}`` of frames f0..f1-1 from ``seg``, the audio of frames
        a_frame..b_frame-1 (the chunk and its context either side; ``feature_chunks``' unit of work)."""
        mfcc_dim = self.cache_manifest["features"]["mfcc"]["shape"][0]
        n_seg = b_frame - a_frame
        out = {"mfcc": afeat.mfcc(seg, SAMPLE_RATE, n_seg, n_mfcc=mfcc_dim), "onset_amp": afeat.onset_amplitude(seg, SAMPLE_RATE, n_seg)}
        if self.hubert is not None:
            out["hubert"] = self.hubert(seg, n_seg)
        keep = slice(f0 - a_frame, f1 - a_frame)
        return {k: v[keep] for k, v in out.items()}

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
        padded = {p: pad_stack(list(np.asarray(parts[p], np.float32)), length, b)[0] for p in names}
        mask = pad_stack(list(np.asarray(parts[names[0]])), length, b)[1]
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
        the joined array. ``generate_many`` with one request (see ``Request`` for the arguments)."""
        req = Request(blocks, n_samples, speaker, words, seed, seed_parts, seed_tokens, n_frames)
        return self.generate_many([req], sampler=sampler, batch_size=1, progress=progress)[0]

    def generate_many(self, requests, *, sampler: SamplerConfig = SamplerConfig(), batch_size: int = BATCH_SIZE,
                      progress: bool = False) -> list[Motion]:
        """Motions for many ``Request``s, in their order (``iter_many``; the first failure is raised)."""
        out: list = [None] * len(requests)
        for i, result in self.iter_many(requests, sampler=sampler, batch_size=batch_size, progress=progress):
            if isinstance(result, BaseException):
                raise result
            out[i] = result
        return out

    def window_sampler(self, sampler: SamplerConfig):
        """The jitted window sampler of these settings (``make_window_sampler``), made once per Generator."""
        key = (sampler, self.task.tcfg.seed_frames)
        if key not in self.samplers:
            self.samplers[key] = make_window_sampler(self.task, sampler, key[1])
        return self.samplers[key]

    def iter_many(self, requests, *, sampler: SamplerConfig = SamplerConfig(), batch_size: int = BATCH_SIZE,
                  progress: bool = False):
        """Yield ``(index, Motion or the exception it failed with)`` for ``requests`` (files of any lengths,
        samples of one file), ``batch_size`` sequences per sampler call.

        The requests are sorted by length and taken ``batch_size`` at a time; a group's windows advance in
        lockstep, and a sequence that has ended (or failed) rides along on a window already computed while
        its rows are dropped. Each sequence's motion is what it gets alone at its seed: its draws come from
        its own key (``make_window_sampler``). Features stream per sequence as in ``generate_stream``, and a
        group's state is dropped when it is yielded, so memory is bounded by ``batch_size`` sequences."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        sample = self.window_sampler(sampler)
        windows_of = [_windows(self.task, r) for r in requests]
        order = sorted(range(len(requests)), key=lambda i: -windows_of[i])
        with tqdm(total=sum(windows_of), desc="generate", unit="window", disable=not progress) as bar:
            for g in range(0, len(order), batch_size):
                members = order[g : g + batch_size]
                group = []
                for i in members:
                    try:
                        group.append(_Stream(self, requests[i]))
                    except Exception as exc:  # noqa: BLE001 - reported for this request; the others go on
                        group.append(exc)
                live = [st for st in group if isinstance(st, _Stream)]
                if live:
                    keys = jnp.stack([st.key for st in live])
                    speakers = jnp.asarray([st.req.speaker for st in live], jnp.int32)
                    for w in range(max(st.n_windows for st in live)):
                        windows = [st.window(w) for st in live]
                        done = [x for x in windows if x is not None]
                        if not done:
                            break
                        feats = {k: np.concatenate([(x if x is not None else done[0])[k] for x in windows]) for k in done[0]}
                        low, hubert, word_ids = self.task.audio_text(feats)
                        seeds = np.stack([st.seed_tokens for st in live])
                        wkeys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, w)
                        tokens = np.asarray(sample(self.params, low, hubert, word_ids, speakers, jnp.asarray(seeds), wkeys))
                        for st, t in zip(live, tokens):
                            bar.update(st.take(w, t))
                for i, st in zip(members, group):
                    if isinstance(st, _Stream):
                        try:
                            st = st.error or st.result()
                        except Exception as exc:  # noqa: BLE001 - this sequence fails; the others go on
                            st = exc
                    yield i, st


def window_features(held: dict, start: int, length: int) -> dict:
    """``{name: [1, length, C]}``: frames start..start+length-1 of the held features ``{name: [F, C]}``;
    past the last frame, the last one repeated (the final partial window)."""
    out = {}
    for k, v in held.items():
        piece = v[start: start + length]
        out[k] = np.concatenate([piece, np.repeat(piece[-1:], length - len(piece), axis=0)])[None]
    return out


def _window_count(n: int, length: int, n_seed: int) -> int:
    """Windows of ``length`` frames, ``n_seed`` carried over, that cover ``n`` frames (the last may be partial)."""
    return max(1, int(np.ceil((n - n_seed) / (length - n_seed)))) if n > length else 1


def _windows(task, req) -> int:
    """How many windows a request's sequence takes (0 when it has no frames; ``_Stream`` reports why)."""
    n = int(req.n_samples / SAMPLE_RATE * FPS) if req.n_frames is None else int(req.n_frames)
    return _window_count(n, task.cfg.length, task.tcfg.seed_frames) if n >= 1 else 0


@dataclasses.dataclass
class Request:
    """One sequence for ``Generator.generate_many``: 16 kHz audio as consecutive ``blocks`` totalling
    ``n_samples`` (``[array]`` for an array; ``AudioStream(path).blocks()`` for a file), the speaker index,
    optional word intervals, the sampling seed. The first window is seeded by the last ``seed_frames``
    frames of ``seed_parts`` (part vectors ``{part: [1, T, P]}``), or by ``seed_tokens`` [seed_frames, C]
    given directly, or by a rest pose. ``n_frames``: generate this many frames (at most the audio's);
    default all the audio's frames, ``floor(duration * 30)``."""

    blocks: object
    n_samples: int
    speaker: int
    words: object = None
    seed: int = 0
    seed_parts: dict | None = None
    seed_tokens: np.ndarray | None = None
    n_frames: int | None = None


class _Stream:
    """One request's state in ``generate_many``: its features (chunk by chunk), the seed of its next window
    and the tokens generated so far."""

    def __init__(self, gen: Generator, req: Request):
        task = gen.task
        self.gen, self.req = gen, req
        self.L, self.n_seed = task.cfg.length, task.tcfg.seed_frames
        n = int(req.n_samples / SAMPLE_RATE * FPS)
        if req.n_frames is not None:
            if not 1 <= req.n_frames <= n:
                raise ModelFileError(f"n_frames {req.n_frames} is outside 1..{n}, the frames the audio covers")
            n = int(req.n_frames)
        if n < 1:
            raise ModelFileError("audio shorter than one motion frame (1/30 s); give a longer recording")
        self.n, self.hop = n, self.L - self.n_seed
        self.n_windows = _window_count(n, self.L, self.n_seed)
        self.seed_tokens = np.zeros((self.L, task.cfg.token_dim), np.float32)
        if req.seed_tokens is not None:
            self.seed_tokens[: self.n_seed] = np.asarray(req.seed_tokens, np.float32).reshape(self.n_seed, task.cfg.token_dim)
        elif req.seed_parts is not None:
            self.seed_tokens[: self.n_seed] = gen.encode(req.seed_parts)[0, -self.n_seed :]
        else:
            self.seed_tokens[: self.n_seed] = gen.rest_tokens(self.L)[: self.n_seed]
        self.key = jax.random.key(req.seed)
        self.chunks = gen.feature_chunks(req.blocks, req.n_samples, n, req.words)
        self.held, self.held_start = None, 0  # features of frames held_start.. (what the next windows need)
        self.out: list = []
        self.last: dict | None = None
        self.error: BaseException | None = None

    def window(self, w: int) -> dict | None:
        """Features ``{name: [1, L, C]}`` of window w (past its last window: the last one again); None once
        the stream has failed (``error`` holds why: a file damaged past its header, say)."""
        if self.error is not None:
            return None
        if w >= self.n_windows:
            return self.last
        try:
            return self._window(w)
        except Exception as exc:  # noqa: BLE001 - this sequence fails; its group goes on
            self.error, self.chunks, self.held = exc, None, None
            return None

    def _window(self, w: int) -> dict:
        s, L = w * self.hop, self.L
        while self.held is None or (self.held_start + len(next(iter(self.held.values()))) < min(self.n, s + L)):
            _, feats = next(self.chunks)
            self.held = feats if self.held is None else {k: np.concatenate([self.held[k], v]) for k, v in feats.items()}
        window = window_features(self.held, s - self.held_start, L)
        nxt = (w + 1) * self.hop
        if nxt > self.held_start:
            self.held = {k: v[nxt - self.held_start :] for k, v in self.held.items()}
            self.held_start = nxt
        self.last = window
        return window

    def take(self, w: int, tokens: np.ndarray) -> int:
        """Keep window w's tokens [L, C] (nothing past the last window); returns windows done (0 or 1)."""
        if w >= self.n_windows or self.error is not None:
            return 0
        if w == self.n_windows - 1:
            self.chunks = self.held = self.last = None  # the audio is no longer needed
        self.out.append(tokens if w == 0 else tokens[self.n_seed :])
        self.seed_tokens = np.zeros_like(self.seed_tokens)
        self.seed_tokens[: self.n_seed] = tokens[-self.n_seed :]
        return 1

    def result(self) -> Motion:
        latents = np.concatenate(self.out)[: self.n]
        poses, trans = parts_to_poses(self.gen.decode_chunked(latents))
        return Motion(poses, trans, np.zeros(300, np.float32), np.zeros((self.n, 100), np.float32), FPS)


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


