"""Time-shuffled copies of a recording, for the controls that tell whether a model listens.

A control generates motion from a shuffled copy of the audio and scores it against the true audio: if the
model follows the audio, the motion lands out of step with the true audio and scores lower. For that to
measure alignment and nothing else, the copy must differ from the original only in time order:

* the words move with their audio (``rearrange``), so the text condition is present in both conditions.
  Generating the control without its words changes what the model is given, not only when (measured on
  the tiny model: docs/stage2_conditioning.md, section 7).
* ``"phrases"`` (the default of ``magjax evaluate --controls``) cuts in the middle of the pauses between
  phrases (non-silent stretches found by ``librosa.effects.split``) and puts the phrases in an order that
  moves every one of them. Each piece is a natural stretch of speech: no onsets are made at the cuts.
* ``"seconds"`` cuts into 1-s blocks (the tail stays last), the control of earlier magjax versions: the
  cuts fall mid-word and add onsets that the true audio does not have.

Recordings with fewer than two phrases fall back to 1-s blocks (``shuffle`` reports which was used).
"""

from __future__ import annotations

import librosa
import numpy as np

from magjax.core.conventions import SAMPLE_RATE
from magjax.readers.textgrid import WordInterval

PAUSE_TOP_DB = 30.0  # a frame is silent when it is this far below the recording's loudest frame
MIN_PAUSE_S = 0.25  # shorter silences (stop closures, gaps between words) do not end a phrase


def pause_cuts(audio: np.ndarray, sr: int = SAMPLE_RATE, top_db: float = PAUSE_TOP_DB, min_pause: float = MIN_PAUSE_S) -> list[int]:
    """Sample indices [0, c_1, ..., len(audio)]: the midpoints of the pauses of at least ``min_pause`` s."""

    speech = librosa.effects.split(np.asarray(audio, np.float32), top_db=top_db, frame_length=1024, hop_length=256)
    mids = [int((end + start) // 2) for (_, end), (start, _) in zip(speech[:-1], speech[1:],
                                                                    strict=True) if (start - end) / sr >= min_pause]
    return [0] + mids + [len(audio)]


def block_cuts(n_samples: int, sr: int = SAMPLE_RATE, seconds: float = 1.0) -> list[int]:
    """[0, sr, 2 sr, ..., len]: whole blocks of ``seconds``, then the remaining tail (if any)."""
    step = int(round(sr * seconds))
    whole = n_samples // step
    return [k * step for k in range(whole + 1)] + ([n_samples] if n_samples > whole * step else [])


def rearrange(audio: np.ndarray, words, cuts: list[int], order, sr: int = SAMPLE_RATE):
    """``(audio, words)`` with piece ``order[0]`` first, then ``order[1]``, ... (piece i: samples
    ``cuts[i]:cuts[i + 1]``). Each word interval moves with the piece it lies in (clipped at the cuts), so
    the words stay on their audio; ``words=None`` stays None."""
    pieces = [(cuts[i], cuts[i + 1]) for i in order]
    out = np.concatenate([audio[a:b] for a, b in pieces]) if pieces else audio[:0]
    if words is None:
        return out, None
    moved, t = [], 0.0
    for a, b in pieces:
        lo, hi = a / sr, b / sr
        for w in words:
            start, end = max(w.start, lo), min(w.end, hi)
            if end > start:
                moved.append(WordInterval(start - lo + t, end - lo + t, w.word))
        t += hi - lo
    return out, tuple(moved)


def shuffle(audio: np.ndarray, words=None, *, how: str = "phrases", sr: int = SAMPLE_RATE, seed: int = 0):
    """``(audio, words, how_used)``: the recording cut by ``how`` ("phrases" or "seconds") and put back in a
    random order (``seed``). By phrase, every phrase moves; with fewer than two phrases it falls back to
    "seconds". By seconds, the order is a permutation of the whole blocks and the tail stays last."""
    if how not in ("phrases", "seconds"):
        raise ValueError(f"unknown shuffle {how!r}: use phrases or seconds")
    rng = np.random.default_rng(seed)
    if how == "phrases":
        cuts = pause_cuts(audio, sr)
        n = len(cuts) - 1
        if n >= 2:
            order = np.arange(n)
            while np.any(order == np.arange(n)):  # a derangement: no phrase stays where it was
                order = rng.permutation(n)
            return (*rearrange(audio, words, cuts, order, sr), "phrases")
    cuts = block_cuts(len(audio), sr)
    whole = len(audio) // sr
    order = list(rng.permutation(whole)) + list(range(whole, len(cuts) - 1))
    return (*rearrange(audio, words, cuts, order, sr), "seconds")


def shuffle_seconds(audio: np.ndarray, sr: int = SAMPLE_RATE, seed: int = 0) -> np.ndarray:
    """The audio cut in 1-s blocks and put back in a random order (the tail stays at the end)."""
    return shuffle(audio, None, how="seconds", sr=sr, seed=seed)[0]
