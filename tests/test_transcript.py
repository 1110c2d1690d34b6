import itertools

import numpy as np
import pytest

from magjax.core.errors import DataError
from magjax.readers.transcript import spread_transcript, transcript_words

SR = 16000


def _bursts(spans, duration):
    t = np.arange(int(duration * SR)) / SR
    on = np.zeros_like(t)
    for a, b in spans:
        on[(t >= a) & (t < b)] = 1.0
    return (on * np.sin(2 * np.pi * 180 * t)).astype(np.float32)


def test_words_are_normalised_like_beat2():
    assert transcript_words("Hello, World! It's 2 o'clock.") == ["hello", "world", "it's", "2", "o'clock"]


def test_words_fall_in_voiced_stretches_in_order_and_cover_the_file():
    audio = _bursts([(0.5, 1.5), (2.5, 3.5)], 4.0)
    iv = spread_transcript("Hello there, big world!", audio)
    words = [w for w in iv if w.word]
    assert [w.word for w in words] == ["hello", "there", "big", "world"]
    assert iv[0].start == 0.0 and iv[-1].end == pytest.approx(4.0)
    assert all(a.end == pytest.approx(b.start) for a, b in itertools.pairwise(iv))  # contiguous, no overlaps
    for w in words:  # every word lies inside a burst (within the analysis hop)
        assert any(a - 0.1 <= w.start and w.end <= b + 0.1 for a, b in [(0.5, 1.5), (2.5, 3.5)]), w
    silence = [w for w in iv if not w.word and w.end - w.start > 0.5]
    assert silence and 1.4 < silence[0].start < 1.7 and 2.3 < silence[0].end < 2.6  # the pause stays silent
    # longer words get more time
    assert (words[1].end - words[1].start) > (words[2].end - words[2].start)


def test_bad_transcripts_are_named():
    with pytest.raises(DataError, match="no words"):
        spread_transcript(" ,. ", _bursts([(0, 1)], 1.0))
    with pytest.raises(DataError, match="silent"):
        spread_transcript("hello", np.zeros(SR, np.float32))
