"""The shuffled copies of a recording that ``magjax evaluate --controls`` generates from."""

import numpy as np
import pytest

from magjax.eval.shuffle import pause_cuts, shuffle, shuffle_seconds
from magjax.readers.textgrid import WordInterval

SR = 16000


def _phrases(lengths=(0.9, 1.7, 1.2, 2.1, 0.7), pause=0.6, seed=0):
    """Tone phrases (each its own pitch, so it can be found again) between silences of ``pause`` s, with a
    word per phrase and '' over the pauses. Returns (audio, words, [(start, end) sample span per phrase])."""
    rng = np.random.default_rng(seed)
    audio, words, spans, t = [], [], [], 0
    for i, dur in enumerate(lengths):
        gap = rng.normal(0, 1e-4, int(pause * SR)).astype(np.float32)
        audio.append(gap)
        words.append(WordInterval(t / SR, (t + len(gap)) / SR, ""))
        t += len(gap)
        n = int(dur * SR)
        tone = (0.5 * np.sin(2 * np.pi * (150 + 40 * i) * np.arange(n) / SR)).astype(np.float32)
        audio.append(tone)
        words.append(WordInterval(t / SR, (t + n) / SR, f"w{i}"))
        spans.append((t, t + n))
        t += n
    tail = rng.normal(0, 1e-4, int(pause * SR)).astype(np.float32)
    audio.append(tail)
    words.append(WordInterval(t / SR, (t + len(tail)) / SR, ""))
    return np.concatenate(audio), tuple(words), spans


def test_phrase_shuffle_cuts_in_the_pauses_moves_every_phrase_and_keeps_the_words_on_their_audio():
    audio, words, spans = _phrases()
    cuts = pause_cuts(audio, SR)
    assert len(cuts) == len(spans) + 1  # one cut per pause between phrases, plus both ends
    for c, (_, end), (start, _) in zip(cuts[1:-1], spans[:-1], spans[1:], strict=True):
        assert end < c < start  # inside the silence, never in a phrase
    out, moved, how = shuffle(audio, words, how="phrases", seed=3)
    assert how == "phrases" and len(out) == len(audio) and np.allclose(np.sort(out), np.sort(audio))
    assert moved[-1].end == pytest.approx(len(out) / SR)  # the words cover the shuffled audio
    for i, (a, b) in enumerate(spans):
        w = next(x for x in moved if x.word == f"w{i}")
        at = int(round(w.start * SR))
        assert at != a  # every phrase moved
        np.testing.assert_array_equal(out[at : at + (b - a)], audio[a:b])  # ... with its word on it
    again = shuffle(audio, words, how="phrases", seed=3)
    np.testing.assert_array_equal(again[0], out)
    assert not np.array_equal(shuffle(audio, words, how="phrases", seed=4)[0], out) or len(spans) < 3


def test_seconds_shuffle_permutes_whole_blocks_and_keeps_the_tail_last():
    audio = np.random.default_rng(0).normal(size=int(5.5 * SR)).astype(np.float32)
    # the 1-s control of earlier versions, written out: the same blocks in the same order
    blocks = [audio[i : i + SR] for i in range(0, len(audio) - SR + 1, SR)]
    order = np.random.default_rng(2).permutation(len(blocks))
    np.testing.assert_array_equal(shuffle_seconds(audio, seed=2), np.concatenate([blocks[i] for i in order] + [audio[5 * SR :]]))
    words = (WordInterval(0.0, 0.5, "a"), WordInterval(0.5, 1.5, "b"), WordInterval(1.5, 5.5, "c"))
    out, moved, how = shuffle(audio, words, how="seconds", seed=2)
    assert how == "seconds"
    # "b" straddles the first cut: its two halves move with their blocks
    assert [w.word for w in moved].count("b") == 2
    assert sum(w.end - w.start for w in moved if w.word == "b") == pytest.approx(1.0)
    full = list(order) + [5]  # output block p holds input block full[p]
    for w in moved:  # every moved interval sits on the audio it was spoken over
        p = int(w.start + 1e-6)
        src = w.start - p + full[p]
        assert next(o for o in words if o.start <= src + 1e-6 < o.end).word == w.word
        i, j, n = int(round(w.start * SR)), int(round(src * SR)), int(round((w.end - w.start) * SR))
        np.testing.assert_array_equal(out[i : i + n], audio[j : j + n])

def test_one_phrase_falls_back_to_seconds_and_bad_names_are_refused():
    audio, words, _ = _phrases(lengths=(3.0,))
    out, _, how = shuffle(audio, words, how="phrases", seed=0)
    assert how == "seconds" and len(out) == len(audio)
    with pytest.raises(ValueError, match="unknown shuffle 'words'"):
        shuffle(audio, words, how="words")
