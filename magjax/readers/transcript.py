"""Word timings for a plain transcript when no forced alignment (TextGrid) is at hand.

``spread_transcript`` is an energy-based approximation, not a forced aligner: it finds the voiced
stretches of the audio (``librosa.effects.split``) and lays the words over them in order, each word
taking a share of the voiced time proportional to its letter count; silences stay empty intervals. Word
*identity* per frame is then right and word *timing* is approximate (typically within a word or two on
read speech). For exact timings run the Montreal Forced Aligner and pass its TextGrid instead.
"""

from __future__ import annotations

import re

import librosa
import numpy as np

from magjax.core.conventions import SAMPLE_RATE
from magjax.core.errors import DataError
from magjax.readers.textgrid import WordInterval

_WORD = re.compile(r"[\w']+", re.UNICODE)


def transcript_words(text: str) -> list[str]:
    """Lower-cased words of ``text`` (punctuation dropped, apostrophes kept), as BEAT2's TextGrids spell them."""
    return [w.lower() for w in _WORD.findall(text)]


def spread_transcript(text: str, audio: np.ndarray, sr: int = SAMPLE_RATE, *, top_db: float = 35.0,
                      min_gap: float = 0.15) -> tuple[WordInterval, ...]:
    """Approximate word intervals for ``text`` spoken in ``audio`` ([S] mono at ``sr``).

    Args:
      top_db: a frame is silent when it is this many dB below the file's peak (librosa.effects.split).
      min_gap: silences shorter than this (seconds) are treated as speech (pauses inside phrases).
    Returns:
      intervals covering [0, duration] in time order; '' marks silence.
    """

    words = transcript_words(text)
    if not words:
        raise DataError("--transcript has no words; give the spoken text, or leave it out to generate from audio only")
    duration = len(audio) / sr
    if len(audio) == 0 or float(np.max(np.abs(audio))) < 1e-4:
        raise DataError("the audio is silent; cannot place the transcript's words (check the file)")
    spans = librosa.effects.split(np.asarray(audio, np.float32), top_db=top_db, frame_length=1024, hop_length=160)
    voiced: list[list[float]] = []
    for s, e in (spans / sr).tolist():
        if voiced and s - voiced[-1][1] < min_gap:
            voiced[-1][1] = float(e)
        else:
            voiced.append([float(s), float(e)])
    if not voiced:
        raise DataError("the audio is silent; cannot place the transcript's words (check the file)")
    total = sum(e - s for s, e in voiced)
    weights = np.asarray([len(w) + 1 for w in words], np.float64)
    bounds = np.concatenate([[0.0], np.cumsum(weights) / weights.sum() * total])  # in voiced-time

    starts = np.cumsum([0.0] + [e - s for s, e in voiced])  # voiced-time where each stretch begins

    def place(v: float) -> tuple[int, float]:  # voiced-time -> (stretch, file time)
        k = int(np.clip(np.searchsorted(starts, v, side="right") - 1, 0, len(voiced) - 1))
        return k, float(min(voiced[k][0] + v - starts[k], voiced[k][1]))

    out: list[WordInterval] = []
    t = 0.0
    for i, w in enumerate(words):
        (ka, a), (kb, b) = place(bounds[i]), place(bounds[i + 1] - 1e-9)
        if ka != kb:  # straddles a silence: keep the word in the stretch holding most of it
            if voiced[ka][1] - a >= b - voiced[kb][0]:
                b = voiced[ka][1]
            else:
                a = voiced[kb][0]
        a = max(a, t)
        if a > t + 1e-6:
            out.append(WordInterval(t, a, ""))
        b = max(b, a + 1e-3)
        out.append(WordInterval(a, b, w))
        t = b
    if t < duration:
        out.append(WordInterval(t, duration, ""))
    return tuple(out)
