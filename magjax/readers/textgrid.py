"""Word alignments from Praat TextGrids (long or short text format), read with praatio."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

from praatio import textgrid as tg

from magjax.core.errors import DataError

#: the largest TextGrid read (praatio parses the whole file in memory)
MAX_TEXTGRID_BYTES = 64 * 2**20


@dataclasses.dataclass(frozen=True)
class WordInterval:
    """One interval of the word tier: ``word`` spoken from ``start`` to ``end`` seconds ('' = silence)."""

    start: float
    end: float
    word: str


def read_word_intervals(path: str | os.PathLike, tier: str | None = None) -> tuple[WordInterval, ...]:
    """Intervals of the word tier, empty (silence) intervals included, in time order.

    Args:
      path: a ``.TextGrid`` file (Montreal Forced Aligner output, long or short format).
      tier: tier name; default: the tier named "words" if there is one, else the first tier (EMAGE
        reads ``tgrid[0]``).
    """

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataError(f"TextGrid not found: {path}")
    if os.path.getsize(path) > MAX_TEXTGRID_BYTES:
        raise DataError(f"{path}: {os.path.getsize(path) / 2**20:.0f} MB is not a word alignment (an hour's MFA TextGrid is "
                        f"under 1 MB; the limit is {MAX_TEXTGRID_BYTES // 2**20} MB); give the TextGrid of this recording")
    try:
        grid = tg.openTextgrid(path, includeEmptyIntervals=True, reportingMode="silence")
    except Exception as exc:  # praatio raises many types (ValueError, IndexError, custom) on bad files
        raise DataError(f"{path}: malformed TextGrid ({type(exc).__name__}: {exc}); re-export it from Praat or MFA") from None
    names = list(grid.tierNames)
    if not names:
        raise DataError(f"{path}: the TextGrid has no tiers; it needs a word tier")
    name = tier or ("words" if "words" in names else names[0])
    if name not in names:
        raise DataError(f"{path}: no tier named {name!r} (tiers: {names})")
    t = grid.getTier(name)
    if not isinstance(t, tg.IntervalTier):
        raise DataError(f"{path}: tier {name!r} is a point tier; the word tier must be an interval tier")
    return tuple(WordInterval(float(s), float(e), str(w).strip()) for s, e, w in t.entries)


def check_coverage(intervals: Sequence[WordInterval], seconds: float, path: str | os.PathLike, slack: float = 1.0) -> None:
    """Raise DataError when a TextGrid's span (its last interval's end; MFA's grids span the recording)
    differs from the audio's duration by more than ``slack`` seconds: it belongs to another recording."""
    end = intervals[-1].end if intervals else 0.0
    if abs(end - seconds) > slack:
        raise DataError(f"{os.fspath(path)}: the TextGrid spans 0-{end:.1f} s but the audio lasts {seconds:.1f} s; "
                        "give the TextGrid of this recording (or leave --textgrid out)")


def write_word_intervals(
    path: str | os.PathLike,
    intervals: Sequence[WordInterval],
    duration: float,
    *,
    fmt: str = "long_textgrid",
) -> None:
    """Write a one-tier ("words") TextGrid covering [0, duration], as MFA does (atomic write).

    Args:
      fmt: ``"long_textgrid"`` or ``"short_textgrid"``.
    """

    entries = [(w.start, w.end, w.word) for w in intervals if w.word]
    tier = tg.IntervalTier("words", entries, 0.0, duration)
    grid = tg.Textgrid(0.0, duration)
    grid.addTier(tier)
    path = os.fspath(path)
    tmp = f"{path}.tmp"
    grid.save(tmp, format=fmt, includeBlankSpaces=True)
    os.replace(tmp, path)
