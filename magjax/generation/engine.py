"""The window engine: the one path from audio to latent tokens that offline, batched and live generation share.

A sequence is generated window by window: window w covers frames ``w * hop .. w * hop + L - 1`` (hop = L - n_seed);
its first ``n_seed`` tokens are given (the previous window's last ones, or the seed motion's), the rest are
sampled with the key ``fold_in(key(seed), w)``. Three pieces:

- ``FeatureGrid``: where the feature chunks fall (``offline``: long chunks with context either side; ``live``:
  one chunk per window's new frames with a short right context);
- ``FeatureChunker``: audio in, in blocks of any size; per-frame features out, chunk by chunk on a grid, as
  soon as a chunk's audio and its right context have arrived (or the audio has ended);
- ``Row``: one sequence between windows (its features, the seed of its next window, its key, the tokens so
  far), and ``WindowEngine.advance``, which runs the next window of a batch of rows in one sampler call.

``Generator.iter_many`` reads each row's audio from its source until its next window is ready and advances a
batch of rows in lockstep; ``GestureStream`` pushes audio into one row and advances it whenever its next window
is ready. Both decode with ``Generator.decode_frames``. Only the grid differs, so a stream on the offline grid
is offline generation.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from magjax.core.conventions import FPS, SAMPLE_RATE, SAMPLES_PER_FRAME
from magjax.core.errors import DataError
from magjax.features.text import word_ids_per_frame


def frames_of(samples: int) -> int:
    """Motion frames that ``samples`` 16 kHz samples cover: ``floor(seconds * 30)``."""
    return int(samples / SAMPLE_RATE * FPS)


def window_count(n: int, length: int, n_seed: int) -> int:
    """Windows of ``length`` frames, ``n_seed`` carried over, that cover ``n`` frames (the last may be partial)."""
    return max(1, int(np.ceil((n - n_seed) / (length - n_seed)))) if n > length else 1


@dataclasses.dataclass(frozen=True)
class FeatureGrid:
    """Where feature chunks fall: chunk 0 covers frames ``0 .. first - 1``, chunk k > 0 the ``step`` frames after
    chunk k - 1; each is computed from its audio plus ``left`` frames of audio before it and ``right`` after."""

    first: int
    step: int
    left: int
    right: int

    @classmethod
    def offline(cls, chunk_frames: int, context_frames: int) -> FeatureGrid:
        """Chunks of ``chunk_frames`` (a multiple of 3) with ``context_frames`` either side: ``Generator``'s grid."""
        return cls(chunk_frames, chunk_frames, context_frames, context_frames)

    @classmethod
    def live(cls, length: int, hop: int, left: int, right: int) -> FeatureGrid:
        """One chunk per window's new frames (the first window's L, then one hop each), ``right`` frames after."""
        return cls(length, hop, left, right)

    @property
    def widest(self) -> int:
        """Frames of audio in the longest segment a chunk is computed from (chunk 0 has no left context)."""
        return max(self.first, self.left + self.step) + self.right + 1

    def chunk(self, k: int) -> tuple[int, int]:
        """Frames ``[f0, f1)`` of chunk k."""
        return (0, self.first) if k == 0 else (self.first + (k - 1) * self.step, self.first + k * self.step)



class ChunkSpan(NamedTuple):
    """Where a feature chunk ends: its last frame + 1 (``stop``), the frame and the sample its audio runs to
    (``audio_stop_frame``, ``audio_stop``: the chunk and its right context), and the samples that must be pushed
    before it can be computed (``needed``)."""

    stop: int
    audio_stop_frame: int
    audio_stop: int
    needed: int

class FeatureChunker:
    """Per-frame features of an audio stream, chunk by chunk on a ``FeatureGrid``.

    ``push`` appends 16 kHz samples (any block size); ``end`` says the audio is complete (and, optionally, how
    many frames to generate); ``chunks`` returns every chunk that can be computed now, in order, as
    ``(f0, {name: [f1 - f0, C]})``. Before the end is known a chunk waits for its audio and more than its right
    context (the audio is then known to go on past it); at the end, the last chunk stops at the last frame and
    takes the audio to its end. Only the audio later chunks still need is held.

    Args:
      extract: ``(segment, a_frame, b_frame, f0, f1) -> {name: [f1 - f0, C]}``, features of frames f0..f1-1
        from the audio of frames a_frame..b_frame-1 (``Generator.chunk_features``).
      grid: the chunk layout.
      vocab, words: the text branch's vocabulary and the word intervals (``word_ids`` per frame), or None.
    """

    def __init__(self, extract, grid: FeatureGrid, vocab=None, words=None):
        self.extract, self.grid, self.vocab, self.words = extract, grid, vocab, words
        self.buf, self.buf_start, self.pushed = np.zeros(0, np.float32), 0, 0
        self.pending: list[np.ndarray] = []  # pushed blocks not yet joined to buf
        self.next_chunk = 0  # index of the next chunk on the grid
        self.end_frames: int | None = None  # frames to generate, once the end is known
        self.end_samples: int | None = None

    def push(self, samples: np.ndarray) -> None:
        """Append live audio samples [N] (16 kHz mono) to the pending input."""
        x = np.asarray(samples, np.float32).reshape(-1)
        if len(x):
            self.pending.append(x)
            self.pushed += len(x)

    def end(self, n_frames: int | None = None, n_samples: int | None = None) -> None:
        """The audio ends after ``n_samples`` samples (default: what was pushed); generate ``n_frames`` frames
        (default all it covers). Offline callers say so before pushing, so chunks near the end use this rule."""
        self.end_samples = self.pushed if n_samples is None else int(n_samples)
        self.end_frames = frames_of(self.end_samples) if n_frames is None else int(n_frames)

    def _span(self) -> ChunkSpan | None:
        """The next chunk's ``ChunkSpan``, or None when it is past the end."""
        f0, f1 = self.grid.chunk(self.next_chunk)
        n = self.end_frames
        if n is None:
            b_frame = f1 + self.grid.right
            return ChunkSpan(f1, b_frame, int(round(b_frame * SAMPLES_PER_FRAME)),
                             int(np.ceil((b_frame + 1) * SAMPLES_PER_FRAME)))  # frames_of(pushed) > b_frame
        if f0 >= n:
            return None
        f1 = min(f1, n)
        b_frame = min(n, f1 + self.grid.right)
        b = self.end_samples if b_frame == n else int(round(b_frame * SAMPLES_PER_FRAME))
        return ChunkSpan(f1, b_frame, b, b)

    def chunks(self) -> list[tuple[int, dict]]:
        """Every chunk whose audio (and right context) has been pushed, in order, as ``(first frame, {name:
        [F, C]})``; the audio before the next chunk's left context is dropped."""
        out = []
        while (span := self._span()) is not None and self.pushed >= span.needed:
            f1, b_frame, b = span.stop, span.audio_stop_frame, span.audio_stop
            f0 = self.grid.chunk(self.next_chunk)[0]
            if self.pending:
                self.buf = np.concatenate([self.buf, *self.pending])
                self.pending = []
            a_frame = max(0, f0 - self.grid.left)
            a = int(round(a_frame * SAMPLES_PER_FRAME))
            feats = self.extract(self.buf[a - self.buf_start: b - self.buf_start], a_frame, b_frame, f0, f1)
            if self.vocab is not None:
                feats["word_ids"] = word_ids_per_frame(self.words, f1 - f0, self.vocab, start=f0)
            out.append((f0, feats))
            self.next_chunk += 1
            drop = int(round(max(0, self.grid.chunk(self.next_chunk)[0] - self.grid.left) * SAMPLES_PER_FRAME)) - self.buf_start
            if drop > 0:  # the next chunk's audio starts here
                self.buf, self.buf_start = self.buf[drop:], self.buf_start + drop
        return out


def window_features(held: dict, start: int, length: int) -> dict:
    """``{name: [1, length, C]}``: frames start..start+length-1 of the held features ``{name: [F, C]}``;
    past the last frame, the last one repeated (the final partial window)."""
    out = {}
    for k, v in held.items():
        piece = v[start: start + length]
        out[k] = np.concatenate([piece, np.repeat(piece[-1:], length - len(piece), axis=0)])[None]
    return out


class Row:
    """One sequence between windows.

    Holds its ``FeatureChunker`` and the features of the frames later windows need, the seed tokens of its next
    window ([L, C], the first ``n_seed`` set), its key, its window index ``window_index`` and every frame's token so far
    (``tokens`` [T, C]). ``source``: an iterator of audio blocks the row reads itself (offline), or None (the
    caller pushes into ``features``). ``hint``: a ``magjax.generation.hints.Hint`` (tokens given on frames
    or parts of the sequence), or None. A row whose audio fails (a file damaged past its header) keeps the error
    in ``error`` and stops taking windows.
    """

    def __init__(self, features: FeatureChunker, *, length: int, n_seed: int, speaker: int, seed: int,
                 seed_tokens: np.ndarray, source=None, hint=None):
        self.features, self.source, self.hint = features, source, hint
        self.length, self.n_seed, self.hop = length, n_seed, length - n_seed
        self.speaker = int(speaker)
        self.key = jax.random.key(seed)
        c = np.shape(seed_tokens)[-1]
        self.seeds = np.zeros((length, c), np.float32)
        self.seeds[:n_seed] = np.asarray(seed_tokens, np.float32).reshape(n_seed, c)
        self._tokens = np.zeros((max(length, 1), c), np.float32)  # capacity doubles as tokens arrive
        self.n_tokens = 0  # tokens so far, counted from the sequence's start
        self.token_offset = 0  # the first token still held (``forget_before``)
        self.window_index = 0
        self.held: dict | None = None  # features of frames held_start .. held_end - 1
        self.held_start = self.held_end = 0
        self.error: BaseException | None = None

    @property
    def tokens(self) -> np.ndarray:
        """[n_tokens - token_offset, C]: the tokens held, frames ``token_offset`` .. ``n_tokens - 1`` (all of
        them unless a stream has called ``forget_before``)."""
        return self._tokens[: self.n_tokens - self.token_offset]

    def forget_before(self, frame: int) -> None:
        """Let go of the tokens before ``frame`` (a live stream that has handed them out and will not read them
        again), so that an hours-long stream holds a bounded number. Compacts once half the buffer is done with."""
        drop = min(frame, self.n_tokens) - self.token_offset
        if drop <= 0 or drop < len(self._tokens) // 2:
            return
        kept = self._tokens[drop: self.n_tokens - self.token_offset]
        buf = np.zeros((max(len(self._tokens) // 2, len(kept), 1), self._tokens.shape[1]), np.float32)
        buf[: len(kept)] = kept
        self._tokens, self.token_offset = buf, self.token_offset + drop

    @property
    def n_windows(self) -> int | None:
        """Windows of the whole sequence, once its end is known."""
        n = self.features.end_frames
        return None if n is None else window_count(n, self.length, self.n_seed)

    @property
    def finished(self) -> bool:
        """Whether every window of the row's sequence has been sampled."""
        return self.n_windows is not None and self.window_index >= self.n_windows

    def window(self) -> dict | None:
        """Features ``{name: [1, L, C]}`` of window ``w`` once all its frames' features are final (reading the
        source as far as that needs), else None; None too once the row has failed or finished."""
        if self.error is not None or self.finished:
            return None
        try:
            while True:
                for f0, feats in self.features.chunks():
                    self.held = feats if self.held is None else {k: np.concatenate([self.held[k], v]) for k, v in feats.items()}
                    self.held_end = f0 + len(next(iter(feats.values())))
                s = self.window_index * self.hop
                n = self.features.end_frames
                if self.held is not None and self.held_end >= (s + self.length if n is None else min(n, s + self.length)):
                    return window_features(self.held, s - self.held_start, self.length)
                if self.source is None:
                    return None
                block = next(self.source, None)
                if block is None:
                    raise DataError(f"the audio ended after {self.features.pushed} samples, before the "
                                    f"{self.features.end_samples} it was said to hold")
                self.features.push(block)
        except Exception as exc:  # noqa: BLE001 - this sequence fails; a batch it belongs to goes on
            self.error, self.source, self.held = exc, None, None
            return None

    def given(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Window ``w``'s given tokens [L, C] (the seed, and the hint's where it gives a channel), the tokens
        given whole [L] bool (the seed's ``n_seed`` and the hint's temporal frames) and the channels given of
        the others [L, C] bool (part hints)."""
        known = np.arange(self.length) < self.n_seed
        if self.hint is None:
            return self.seeds, known, np.zeros(self.seeds.shape, bool)
        tok, giv = self.hint.window(self.window_index * self.hop, self.length)
        whole = giv.all(-1)
        known = known | whole
        channels = giv & ~known[:, None]
        # a later window's seed already holds the hint where it gives (kept exactly by the window before)
        return np.where(giv, tok, self.seeds).astype(np.float32), known, channels

    def take(self, tokens: np.ndarray) -> None:
        """Keep window ``w``'s tokens [L, C] (the first window all of them, later ones past the seed) and make
        its last ``n_seed`` the next window's seed."""
        new = tokens if self.window_index == 0 else tokens[self.n_seed:]
        n = self.features.end_frames
        keep = len(new) if n is None else max(0, min(len(new), n - self.n_tokens))
        held = self.n_tokens - self.token_offset
        if held + keep > len(self._tokens):
            grown = np.zeros((max(2 * len(self._tokens), held + keep), self._tokens.shape[1]), np.float32)
            grown[:held] = self.tokens
            self._tokens = grown
        self._tokens[held: held + keep] = new[:keep]
        self.n_tokens += keep
        self.seeds = np.zeros_like(self.seeds)
        self.seeds[: self.n_seed] = tokens[-self.n_seed:]
        self.window_index += 1
        nxt = self.window_index * self.hop  # features before the next window's start are no longer needed
        if self.held is not None and nxt > self.held_start:
            self.held = {k: v[nxt - self.held_start:] for k, v in self.held.items()}
            self.held_start = nxt
        if self.finished:
            self.source = self.held = None  # the audio is no longer needed


@dataclasses.dataclass
class WindowEngine:
    """The jitted window sampler of one set of settings over a trained model's params: ``advance`` runs the
    next window of a batch of rows in one call."""

    model: object  # magjax.trained.GestureModel
    sample: object  # make_window_sampler's function
    hinted: object = None  # its hinted twin (make_window_sampler(..., hinted=True)), for rows with hints

    def advance(self, rows: list[Row], windows: list[dict | None]) -> int:
        """Sample window ``row.window_index`` of every row from ``windows`` (its features, or None for a row that rides
        along: finished or failed, its slot filled with another row's features, its result dropped). Each
        row's draws come from ``fold_in(row.key, row.window_index)``, so a row gets the same tokens alone or batched.
        Returns how many rows took a window."""
        ready = [x for x in windows if x is not None]
        if not ready:
            return 0
        feats = {k: np.concatenate([(x if x is not None else ready[0])[k] for x in windows]) for k in ready[0]}
        low, hubert, word_ids = self.model.audio_text(feats)
        keys = jax.vmap(jax.random.fold_in)(jnp.stack([r.key for r in rows]), jnp.asarray([r.window_index for r in rows], jnp.uint32))
        speakers = jnp.asarray([r.speaker for r in rows], jnp.int32)
        given = [r.given() for r in rows]
        seeds, known, channels = (np.stack(g) for g in zip(*given, strict=True))
        n_seed = rows[0].n_seed
        if not (known[:, n_seed:].any() or channels.any()):  # only seeds: the plain sampler
            tokens = self.sample(self.model.params, low, hubert, word_ids, speakers, jnp.asarray(seeds), keys)
        else:
            if self.hinted is None:
                raise ValueError("this WindowEngine has no hinted sampler; make it with Generator.engine")
            tokens = self.hinted(self.model.params, low, hubert, word_ids, speakers, jnp.asarray(seeds), keys, jnp.asarray(known),
                                 jnp.asarray(channels) if channels.any() else None)
        tokens = np.asarray(tokens)
        taken = 0
        for row, x, t in zip(rows, windows, tokens, strict=True):
            if x is not None:
                row.take(t)
                taken += 1
        return taken
