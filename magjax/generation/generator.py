"""Long-form generation: speech audio (+ optional words) -> BEAT2-format SMPL-X motion.

The path: audio -> per-frame features (the cache's extractors, same settings) chunk by chunk -> windows of L
frames with ``n_seed`` frames carried over (hop L - n_seed; the first window is seeded by given motion or a
rest pose; the last partial window is generated too) -> the jitted window sampler -> latent tokens of every
frame -> the frozen stage-1 decoders over the whole sequence (in fixed windows of tokens, padded and
masked: one compiled program for every length) -> per-part rot6d -> axis-angle poses. The window loop is
``magjax.generation.engine``'s, shared with live generation (``magjax.generation.stream``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Sequence

import jax
import numpy as np
from tqdm import tqdm

from magjax.body import default_body_model, motion_to_parts
from magjax.body.frames import map_frames
from magjax.body.geometry import rot6d_to_axis_angle
from magjax.body.parts import merge_parts, split_parts
from magjax.core.buckets import bucket_length, pad_stack
from magjax.core.conventions import SAMPLE_RATE, SAMPLES_PER_FRAME
from magjax.core.errors import DataError, ModelFileError
from magjax.core.parts import PartSpec, holder
from magjax.features import audio as afeat
from magjax.features.hubert import HubertFeatures
from magjax.features.live_hubert import LiveHubert
from magjax.features.provenance import hash_weights
from magjax.generation.engine import FeatureChunker, FeatureGrid, Row, WindowEngine, frames_of, window_count
from magjax.generation.hints import join_hint
from magjax.generation.sampling import SamplerConfig, make_window_sampler
from magjax.kernels import rows_dense
from magjax.readers.beat2 import Motion
from magjax.trained.load import load_model
from magjax.trained.model import GestureModel, codec_programs

#: sequences per sampler call in ``Generator.iter_many``: the most windows per second measured on 2 CPU cores
#: (BENCHMARKS.md, "Batched generation")
BATCH_SIZE = 16


@dataclasses.dataclass
class Generator:
    """A trained model (``GestureModel``) ready to sample: ``Generator.load(workdir)``, or
    ``Generator.from_model(model)``. ``hubert``: the HuBERT feature extractor when the model has a HuBERT branch."""

    model: GestureModel
    hubert: object | None = None
    samplers: dict = dataclasses.field(default_factory=dict)  # compiled window samplers by (settings, seeds)
    _rest: dict = dataclasses.field(default_factory=dict)  # rest-pose tokens by length
    _jitted: dict = dataclasses.field(default_factory=dict)  # this run's jitted VAE encode / decode

    @classmethod
    def load(cls, workdir: str, *, hubert_model: str | None = None, hubert_backend: str = "flax") -> Generator:
        """The stage-2 run in ``workdir`` (``magjax.trained.load_model``); see ``from_model`` for the rest."""
        return cls.from_model(load_model(workdir), hubert_model=hubert_model, hubert_backend=hubert_backend)

    @classmethod
    def from_model(cls, model: GestureModel, *, hubert_model: str | None = None, hubert_backend: str = "flax") -> Generator:
        """``model`` ready to sample. ``hubert_model`` replaces the HuBERT directory its features record
        (``FeatureSpec.hubert``; the same weights required: checked by hash); ``hubert_backend`` is ``flax``
        (no torch) or ``torch``."""
        hubert = None
        if model.cfg.fusion.hubert_dim:
            prov = model.features.hubert
            path = hubert_model or prov["model_path"]
            if not os.path.isdir(path):
                raise ModelFileError(f"the HuBERT checkpoint the model's features were made with is not at {path}; give its "
                                     "directory as hubert_model")
            if hash_weights(path) != prov["weights_sha256"]:
                raise ModelFileError(f"{path}: not the HuBERT weights the model's features were made with (sha256 "
                                     f"{prov['weights_sha256'][:12]}...); give that checkpoint as hubert_model")
            hubert = HubertFeatures(path, prov["layer"], backend=hubert_backend,
                                    chunk_seconds=prov.get("chunk_seconds", 30.0), context_seconds=prov.get("context_seconds", 1.0))
        return cls(model, hubert)

    @property
    def vocab(self):
        """The text branch's vocabulary (None without one)."""
        return self.model.features.vocab

    # ------------------------------------------------------------------ features, chunk by chunk
    CHUNK_FRAMES = 1800  # 60 s of frames per feature chunk (a multiple of 3: chunk starts fall on whole samples)
    CONTEXT_FRAMES = 60  # 2 s of audio either side of a chunk (librosa's windows and HuBERT see past the edge)

    def offline_grid(self) -> FeatureGrid:
        """The feature grid of offline generation: ``CHUNK_FRAMES`` per chunk, ``CONTEXT_FRAMES`` either side."""
        return FeatureGrid.offline(self.CHUNK_FRAMES, self.CONTEXT_FRAMES)

    def chunker(self, grid: FeatureGrid, words=None, hubert_context: float | None = None) -> FeatureChunker:
        """A ``FeatureChunker`` of this run's features (and word ids when it has a text branch) on ``grid``.
        On a grid other than the offline one (live chunks: seconds, not a minute) HuBERT runs one of two ways:
        ``hubert_context`` seconds given, a ``LiveHubert`` of the stream (its front-end once per sample on the
        offline grid's frame phase, the transformer over that much context per chunk); None, every chunk from its
        own audio at the grid's widest segment (one compiled shape with no padding past it; also the torch backend's way)."""
        if grid == self.offline_grid():
            return FeatureChunker(self.chunk_features, grid, self.vocab, words)
        if hubert_context is not None and self.hubert is not None and self.hubert.backend == "flax":
            live = LiveHubert(self.hubert, hubert_context)
            return FeatureChunker(functools.partial(self.chunk_features, hubert=live), grid, self.vocab, words)
        width = int(np.ceil(grid.widest * SAMPLES_PER_FRAME))
        return FeatureChunker(functools.partial(self.chunk_features, width=width), grid, self.vocab, words)

    def features(self, audio: np.ndarray, n_frames: int, words=None) -> dict:
        """Per-frame features of a whole array, ``{name: [T, C]}`` (the chunks of ``feature_chunks`` joined)."""
        parts = [f for _, f in self.feature_chunks([audio], len(audio), n_frames, words)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def feature_chunks(self, blocks, n_samples: int, n_frames: int, words=None):
        """Yield ``(first frame, {name: [F, C]})`` for frames 0..n_frames-1 in order, chunk by chunk on the offline
        grid. ``blocks``: the 16 kHz mono audio in consecutive pieces of any size (``AudioStream.blocks()``)
        totalling ``n_samples``. Only a chunk's audio is ever held: memory does not grow with the file."""
        chunker = self.chunker(self.offline_grid(), words)
        chunker.end(n_frames, n_samples)
        for block in blocks:
            chunker.push(block)
            yield from chunker.chunks()
        yield from chunker.chunks()

    def chunk_features(self, seg: np.ndarray, a_frame: int, b_frame: int, f0: int, f1: int, width: int | None = None,
                       hubert: LiveHubert | None = None) -> dict:
        """Audio features ``{name: [f1 - f0, C]}`` of frames f0..f1-1 from ``seg``, the audio of frames
        a_frame..b_frame-1 (the chunk and its context either side; ``feature_chunks``' unit of work).
        ``width``: HuBERT's input padding (``HubertFeatures.frames``); the features do not depend on it.
        ``hubert``: a stream's ``LiveHubert``, which computes the chunk's HuBERT features instead."""
        mfcc_dim = self.model.features.mfcc_dim
        n_seg = b_frame - a_frame
        out = {"mfcc": afeat.mfcc(seg, SAMPLE_RATE, n_seg, n_mfcc=mfcc_dim), "onset_amp": afeat.onset_amplitude(seg, SAMPLE_RATE, n_seg)}
        if self.hubert is not None and hubert is None:
            out["hubert"] = self.hubert(seg, n_seg, width=width)
        keep = slice(f0 - a_frame, f1 - a_frame)
        out = {k: v[keep] for k, v in out.items()}
        if hubert is not None:
            out["hubert"] = hubert(seg, a_frame, b_frame, f0, f1)
        return out

    def motion_parts(self, motion: Motion) -> dict:
        """Part vectors [1, T, P] of a BEAT2 motion (foot contact on the built-in skeleton)."""

        specs = self.model.codec.specs
        face = holder(specs, "expressions") is not None  # its coefficients fill the part holding them
        parts = motion_to_parts(default_body_model(), motion.poses, motion.trans, motion.betas,
                                motion.expressions if face else None, parts=specs)
        return {k: v[None] for k, v in parts.items()}

    def rest_tokens(self, length: int) -> np.ndarray:
        """Latent tokens of a rest pose (identity rotations, zero translation, feet on the ground)."""
        if length not in self._rest:
            self._rest[length] = self._encode_rest(length)
        return self._rest[length]

    def _encode_rest(self, length: int) -> np.ndarray:
        rot6d = np.tile(np.asarray([1, 0, 0, 0, 1, 0], np.float32), (1, length, 55, 1))
        parts = split_parts(rot6d, np.zeros((1, length, 3), np.float32), np.ones((1, length, 4), np.float32),
                            self.model.codec.specs)
        return np.asarray(self.encode(parts))[0]

    def encode(self, parts) -> np.ndarray:
        """Part vectors ``{part: [B, T, P]}`` (T a multiple of the stride) -> stage-2 tokens [B, T / stride, C].

        Jitted, with T padded (masked) to a multiple of ``LENGTH_STEP`` frames: one program per bucket."""
        if "encode" not in self._jitted:
            self._jitted["encode"] = codec_programs(self.model.codec.cfg)[0]
        names = self.model.codec.parts
        b, n = np.shape(parts[names[0]])[:2]
        length = bucket_length(n, LENGTH_STEP)
        padded = {p: pad_stack(list(np.asarray(parts[p], np.float32)), length, b)[0] for p in names}
        mask = pad_stack(list(np.asarray(parts[names[0]])), length, b)[1]
        codec = self.model.codec
        out = np.asarray(self._jitted["encode"](codec.params, codec.norm, padded, mask))
        return out[:, : n // codec.stride]

    def decode_padded(self, tokens: np.ndarray, length: int) -> dict:
        """Tokens [T, C] padded (masked) to ``length`` tokens, decoded: ``{part: [T * stride, P]}`` (one compiled
        program per ``length``)."""
        if "decode" not in self._jitted:
            self._jitted["decode"] = codec_programs(self.model.codec.cfg)[1]
        n, codec = len(tokens), self.model.codec
        x, mask = pad_stack([np.asarray(tokens, np.float32)], length, 1)
        out = self._jitted["decode"](codec.params, codec.norm, x, mask)
        return {p: np.asarray(v)[0, : n * codec.stride] for p, v in out.items()}

    def decode(self, tokens: np.ndarray) -> dict:
        """Tokens [T, C] -> decoded part vectors ``{part: [T * stride, P]}`` in one call, T padded (masked) to
        a multiple of ``LENGTH_STEP`` tokens (one program per bucket); equal to decoding it unpadded."""
        return self.decode_padded(tokens, bucket_length(len(tokens), LENGTH_STEP))

    def decode_frames(self, tokens: np.ndarray, start: int, stop: int, chunk: int, context: int) -> dict:
        """Decoded part vectors ``{part: [(stop - start) * stride, P]}`` of tokens ``start .. stop - 1`` of
        ``tokens`` [T, C], in pieces of ``chunk`` tokens with up to ``context`` tokens either side (those
        past ``stop`` too, up to T), each padded (masked) to ``chunk + 2 * context``: one compiled program for
        any length, memory bounded by the piece. Equal to decoding the whole sequence while ``context`` covers
        the decoders' receptive field (a few tokens)."""
        s, out = self.model.codec.stride, {}
        for p0 in range(start, stop, chunk):
            p1 = min(stop, p0 + chunk)
            a, b = max(0, p0 - context), min(len(tokens), p1 + context)
            part = self.decode_padded(tokens[a:b], chunk + 2 * context)
            for k, v in part.items():
                out.setdefault(k, []).append(v[(p0 - a) * s: (p1 - a) * s])
        return {k: np.concatenate(v) for k, v in out.items()}

    def decode_chunked(self, tokens: np.ndarray, chunk: int = 1024, context: int = 64) -> dict:
        """All of ``tokens`` [T, C] through ``decode_frames``: ``{part: [T * stride, P]}``."""
        return self.decode_frames(tokens, 0, len(tokens), chunk, context)

    # ------------------------------------------------------------------ long form
    def generate(self, audio: np.ndarray, *, speaker: int, words=None, seed: int = 0, sampler: SamplerConfig = SamplerConfig(),
                 seed_parts: dict | None = None, seed_tokens: np.ndarray | None = None, n_frames: int | None = None,
                 hint=None, progress: bool = False) -> Motion:
        """Motion for ``audio`` (16 kHz mono array): ``floor(duration * 30)`` frames (or ``n_frames``), BEAT2 layout;
        ``hint`` (``magjax.generation.hints.make_hint``) kept where it gives."""
        return self.generate_blocks([audio], len(audio), speaker=speaker, words=words, seed=seed, sampler=sampler,
                                    seed_parts=seed_parts, seed_tokens=seed_tokens, n_frames=n_frames, hint=hint, progress=progress)

    def generate_blocks(self, blocks, n_samples: int, *, speaker: int, words=None, seed: int = 0,
                        sampler: SamplerConfig = SamplerConfig(), seed_parts: dict | None = None,
                        seed_tokens: np.ndarray | None = None, n_frames: int | None = None, hint=None,
                        progress: bool = False) -> Motion:
        """Motion for audio given as consecutive 16 kHz blocks (``AudioStream(path).blocks()``) totalling
        ``n_samples``: features are computed chunk by chunk as the windows reach them and dropped once
        used, so the working memory is bounded whatever the length; the same motion as ``generate`` on
        the joined array. ``generate_many`` with one request (see ``Request`` for the arguments)."""
        req = Request(blocks, n_samples, speaker, words, seed, seed_parts, seed_tokens, n_frames, hint)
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

    def window_sampler(self, sampler: SamplerConfig, n_known: int | None = None):
        """The jitted window sampler of these settings (``make_window_sampler``), made once per Generator;
        ``n_known``: the tokens given at a window's start (default the run's seed frames)."""
        key = (_resolved(sampler), n_known or self.model.seed_frames)
        if key not in self.samplers:
            self.samplers[key] = make_window_sampler(self.model, key[0], key[1])
        return self.samplers[key]

    def window_sampler_hinted(self, sampler: SamplerConfig):
        """The hinted window sampler of these settings (known tokens anywhere), made once per Generator."""
        key = (_resolved(sampler), self.model.seed_frames, "hinted")
        if key not in self.samplers:
            self.samplers[key] = make_window_sampler(self.model, key[0], key[1], hinted=True)
        return self.samplers[key]

    def engine(self, sampler: SamplerConfig, n_known: int | None = None) -> WindowEngine:
        """The ``WindowEngine`` of these sampler settings over this run (its hinted sampler compiles only
        when a window has a hint); ``n_known``: tokens given at each window's start (default the seed frames;
        a short-hop stream's windows know all but their last hop)."""
        return WindowEngine(self.model, self.window_sampler(sampler, n_known), self.window_sampler_hinted(sampler))

    def seed_tokens(self, seed_tokens: np.ndarray | None = None, seed_parts: dict | None = None) -> np.ndarray:
        """The first window's seed [seed_frames, C]: ``seed_tokens`` as given, else the last frames of
        ``seed_parts`` (part vectors ``{part: [1, T, P]}``) encoded, else a rest pose's."""
        n_seed, c = self.model.seed_frames, self.model.cfg.token_dim
        if seed_tokens is not None:
            return np.asarray(seed_tokens, np.float32).reshape(n_seed, c)
        if seed_parts is not None:
            return self.encode(seed_parts)[0, -n_seed:]
        return self.rest_tokens(self.model.length)[:n_seed]

    def row(self, grid: FeatureGrid, *, speaker: int, seed: int = 0, words=None, seed_tokens: np.ndarray | None = None,
            source=None, hint=None, n_known: int | None = None, hubert_context: float | None = None) -> Row:
        """A ``Row`` of this run on ``grid``, seeded by ``seed_tokens`` [seed_frames, C] (default a rest pose),
        keeping ``hint`` (``magjax.generation.hints.Hint``) where it gives. ``n_known``: tokens given at each
        window's start (default the seed frames); more hold the seed's first frame before it.
        ``hubert_context``: live chunks' HuBERT context (``chunker``)."""
        n_seed = self.model.seed_frames
        k = n_known or n_seed
        tokens = self.seed_tokens(seed_tokens)
        if k > n_seed:
            tokens = np.concatenate([np.repeat(tokens[:1], k - n_seed, axis=0), tokens])
        return Row(self.chunker(grid, words, hubert_context), length=self.model.length, n_seed=k, speaker=speaker, seed=seed,
                   seed_tokens=tokens, source=source, hint=hint)

    def request_row(self, req: Request) -> Row:
        """The ``Row`` of an offline request: the offline grid, its end known, its blocks as the source."""
        n = frames_of(req.n_samples)
        if req.n_frames is not None:
            if not 1 <= req.n_frames <= n:
                raise ModelFileError(f"n_frames {req.n_frames} is outside 1..{n}, the frames the audio covers")
            n = int(req.n_frames)
        if n < 1:
            raise ModelFileError("audio shorter than one motion frame (1/30 s); give a longer recording")
        if req.hint is not None and len(req.hint) != n:
            raise DataError(f"the hint has {len(req.hint)} frames, the sequence {n}; give a hint of the sequence's length")
        if req.hint is not None and (req.hint.specs != self.model.codec.specs or req.hint.tokens.shape[1] != self.model.cfg.token_dim):
            raise DataError(f"the hint holds parts {[p.name for p in req.hint.specs]} in {req.hint.tokens.shape[1]} channels, the model "
                            f"{list(self.model.codec.parts)} in {self.model.cfg.token_dim}; make the hint with this model (make_hint)")
        row = self.row(self.offline_grid(), speaker=req.speaker, seed=req.seed, words=req.words,
                       seed_tokens=self.seed_tokens(req.seed_tokens, req.seed_parts), source=iter(req.blocks), hint=req.hint)
        row.features.end(n, req.n_samples)
        return row

    def motion(self, row: Row) -> Motion:
        """The finished row's motion: its tokens decoded (``decode_chunked``) and turned into BEAT2 poses; with a
        hint, joined with what it keeps as ``Hint.join`` says (``hints.join_hint``: by default each part the hint
        keeps is the hint's own pose on the frames it keeps it, and the generated frames next to them carry the
        difference, eased out over half a second), on the hint's body shape. A hint of tokens
        only gives the decode of the row's tokens (its kept tokens among them)."""
        body = parts_to_poses(self.decode_chunked(row.tokens), self.model.codec.specs)  # (poses, trans, expressions)
        hint = row.hint
        if hint is None:
            return Motion.from_poses(*body)
        motion = Motion.from_poses(*join_hint(hint, body))
        return motion if hint.betas is None else dataclasses.replace(motion, betas=np.asarray(hint.betas, np.float32))

    def iter_many(self, requests, *, sampler: SamplerConfig = SamplerConfig(), batch_size: int = BATCH_SIZE,
                  progress: bool = False, on_progress=None):
        """Yield ``(index, Motion or the exception it failed with)`` for ``requests`` (files of any lengths,
        samples of one file), ``batch_size`` sequences per sampler call. ``progress``: a tqdm bar of the
        windows; ``on_progress(done, total)``: called with the windows sampled so far after each sampler call.

        The requests are sorted by length and taken ``batch_size`` at a time; a group's rows advance in
        lockstep (``WindowEngine.advance``), and a row that has ended (or failed) rides along while its result
        is dropped. Each sequence's motion is what it gets alone at its seed: its draws come from its own key.
        Features stream per row from its audio blocks, and a group is dropped when it is yielded, so memory is
        bounded by ``batch_size`` sequences."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        engine = self.engine(sampler)
        windows_of = [_windows(self.model, r) for r in requests]
        order = sorted(range(len(requests)), key=lambda i: -windows_of[i])
        total, done = sum(windows_of), 0
        with tqdm(total=total, desc="generate", unit="window", disable=not progress) as bar:
            for g in range(0, len(order), batch_size):
                members = order[g: g + batch_size]
                group = []
                for i in members:
                    try:
                        group.append(self.request_row(requests[i]))
                    except Exception as exc:  # noqa: BLE001 - reported for this request; the others go on
                        group.append(exc)
                rows = [r for r in group if isinstance(r, Row)]
                while rows and (taken := engine.advance(rows, [r.window() for r in rows])):
                    bar.update(taken)
                    done += taken
                    if on_progress is not None:
                        on_progress(done, total)
                for i, row in zip(members, group, strict=True):
                    if isinstance(row, Row):
                        try:
                            row = row.error or self.motion(row)
                        except Exception as exc:  # noqa: BLE001 - this sequence fails; the others go on
                            row = exc
                    yield i, row


def _windows(model: GestureModel, req) -> int:
    """How many windows a request's sequence takes (0 when it has no frames; ``request_row`` says why)."""
    n = frames_of(req.n_samples) if req.n_frames is None else int(req.n_frames)
    return window_count(n, model.length, model.seed_frames) if n >= 1 else 0


@dataclasses.dataclass
class Request:
    """One sequence for ``Generator.generate_many``: 16 kHz audio as consecutive ``blocks`` totalling
    ``n_samples`` (``[array]`` for an array; ``AudioStream(path).blocks()`` for a file), the speaker index,
    optional word intervals, the sampling seed. The first window is seeded by the last ``seed_frames``
    frames of ``seed_parts`` (part vectors ``{part: [1, T, P]}``), or by ``seed_tokens`` [seed_frames, C]
    given directly, or by a rest pose. ``n_frames``: generate this many frames (at most the audio's);
    default all the audio's frames, ``floor(duration * 30)``. ``hint``: a ``magjax.generation.hints.Hint`` of
    those frames (``make_hint``), kept where it gives."""

    blocks: object
    n_samples: int
    speaker: int
    words: object = None
    seed: int = 0
    seed_parts: dict | None = None
    seed_tokens: np.ndarray | None = None
    n_frames: int | None = None
    hint: object = None


LENGTH_STEP = 256  # encode / decode pad sequences (masked) to a multiple of this many frames / tokens


POSE_CHUNK = 512  # frames per call of the jitted per-frame conversion (one compiled shape for any length)


@functools.partial(jax.jit, static_argnames="specs")
def _parts_to_poses_chunk(parts, specs):
    body = merge_parts(parts, specs)
    return rot6d_to_axis_angle(body.rot6d).reshape(body.rot6d.shape[0], 165), body.trans, body.expressions


def _resolved(sampler: SamplerConfig) -> SamplerConfig:
    """``sampler`` with ``chain_kernel`` decided (None: whether this thread's programs use the chain kernel now),
    so that the choice is part of the sampler cache's key and of the program compiled for it."""
    if sampler.chain_kernel is not None:
        return sampler
    return dataclasses.replace(sampler, chain_kernel=rows_dense.active())


def parts_to_poses(parts: dict, specs: Sequence[PartSpec]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decoded part vectors ``{part: [T, P]}`` of the split ``specs`` (``MotionCodec.specs``) -> (BEAT2
    ``poses`` [T, 165] axis-angle, joints no part holds at identity; ``trans`` [T, 3]; ``expressions``
    [T, 100], zero where no part holds them), in fixed chunks of ``POSE_CHUNK`` frames (the conversion is per
    frame, so padding the last chunk changes nothing) so that files of every length share one compiled function."""
    keys = list(parts)
    specs = tuple(specs)
    return map_frames(lambda *v: _parts_to_poses_chunk(dict(zip(keys, v, strict=True)), specs), *(parts[k] for k in keys), chunk=POSE_CHUNK)


