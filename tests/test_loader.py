import json

import numpy as np
import pytest

from magjax.core.errors import DataError
from magjax.data.cache import FeatureCache
from magjax.data.loader import WindowSource, sequences, train_batches

FIELDS = ("upper", "hands", "lower", "mfcc", "word_ids")


@pytest.fixture(scope="module")
def cache(tiny_cache):
    return FeatureCache(tiny_cache)


def _take(it, n):
    return [next(it) for _ in range(n)]


def _same(a, b):
    return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b, strict=True) for k in x)


def test_batches_have_the_right_shapes_and_content(cache):
    it = train_batches(cache, "train", FIELDS, 8, seed=0, process_index=0, process_count=1)
    b = next(it)
    assert {k: v.shape for k, v in b.items()} == {"speaker": (8,), "upper": (8, 32, 78), "hands": (8, 32, 180),
                                                  "lower": (8, 32, 61), "mfcc": (8, 32, 13), "word_ids": (8, 32)}
    assert b["word_ids"].dtype == np.int32 and b["speaker"].dtype == np.int32
    src = WindowSource(cache, "train", FIELDS)
    rows = {tuple(src[i]["upper"][0, :4]): i for i in range(len(src))}
    for j in range(8):  # each batch row is one window of the cache, with its own speaker
        i = rows[tuple(b["upper"][j, 0, :4])]
        seq, start, _ = src.index[i]
        np.testing.assert_array_equal(b["mfcc"][j], cache.array("train", "mfcc")[start : start + 32])
        assert b["speaker"][j] == cache.sequences("train")[seq]["speaker"]


def test_deterministic_by_seed_and_reshuffled_per_epoch(cache):
    n = len(WindowSource(cache, "train", ("upper",)))
    kw = dict(process_index=0, process_count=1)
    a = _take(train_batches(cache, "train", ("upper",), 2, seed=3, **kw), 10)
    b = _take(train_batches(cache, "train", ("upper",), 2, seed=3, **kw), 10)
    c = _take(train_batches(cache, "train", ("upper",), 2, seed=4, **kw), 10)
    assert _same(a, b) and not _same(a, c)
    order = lambda seed, epochs: np.concatenate([x["upper"][:, 0, 0] for x in _take(
        train_batches(cache, "train", ("upper",), 1, seed=seed, **kw), n * epochs)])
    two = order(3, 2)
    assert sorted(two[:n]) == sorted(two[n:]) and not np.array_equal(two[:n], two[n:])


def test_state_restores_the_identical_batches(cache):
    kw = dict(seed=1, process_index=0, process_count=1)
    it = train_batches(cache, "train", FIELDS, 4, **kw)
    _take(it, 5)
    state = json.loads(json.dumps(it.get_state()))  # it survives a JSON round trip (checkpoint metadata)
    expected = _take(it, 6)
    fresh = train_batches(cache, "train", FIELDS, 4, **kw)
    fresh.set_state(state)
    assert _same(_take(fresh, 6), expected)


def test_each_process_reads_its_slice_of_the_global_batch(cache):
    full = _take(train_batches(cache, "train", FIELDS, 8, seed=2, process_index=0, process_count=1), 4)
    parts = [_take(train_batches(cache, "train", FIELDS, 8, seed=2, process_index=p, process_count=2), 4) for p in (0, 1)]
    for step in range(4):
        for k in full[step]:
            np.testing.assert_array_equal(np.concatenate([parts[0][step][k], parts[1][step][k]]), full[step][k])
    with pytest.raises(DataError, match="not divisible by the 3 processes"):
        train_batches(cache, "train", FIELDS, 8, process_index=0, process_count=3)


def test_test_split_yields_whole_sequences(cache):
    seqs = list(sequences(cache, "test", ("upper", "word_ids")))
    assert [info["frames"] for info, _ in seqs] == [360, 360]
    assert seqs[0][1]["upper"].shape == (1, 360, 78) and seqs[1][1]["speaker"].tolist() == [1]
    with pytest.raises(DataError, match="different lengths|fewer than one batch"):
        train_batches(cache, "test", ("upper",), 3, process_index=0, process_count=1)


def test_loader_names_missing_features(cache):
    with pytest.raises(DataError, match="lacks hubert"):
        train_batches(cache, "train", ("upper", "hubert"), 2, process_index=0, process_count=1)
