"""grain loaders over a feature cache: shuffled training batches, and whole test sequences.

A batch is a dict of numpy arrays (``upper [b, L, 78]``, ``word_ids [b, L]`` int32, ``speaker [b]``
int32, per-window embeddings ``[b, D]``) ready for ``jax.make_array_from_process_local_data``.

Determinism: the window order is grain's shuffle of epoch e seeded by (seed, e); batches are cut from
the concatenated epochs. With several processes each global batch is split in ``process_count`` equal
slices and process p reads only slice p (only its rows are read from disk). ``it.get_state()`` is a small
JSON-able dict; saving it with the checkpoint and ``it.set_state(...)`` on a freshly built loader with the
same arguments continues with the identical batches.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import grain
import jax
import numpy as np

from magjax.core.errors import DataError
from magjax.core.parts import PartSpec
from magjax.data.cache import FeatureCache

# grain's defaults (16 threads, 500 elements ahead) suit remote files of small records; here an element is a
# whole batch cut from a local memmap in a few milliseconds, so one thread a few batches ahead keeps a
# step fed, and sixteen would take the cores (and the GIL) from the step and its compiles.
READ_OPTIONS = grain.ReadOptions(num_threads=1, prefetch_buffer_size=4)


def _plan(cache: FeatureCache, fields: Sequence[str | PartSpec]) -> tuple[tuple[str, ...], dict]:
    """(the stored fields to read, {part name: (stored fields, column index)} for the ``PartSpec`` fields not
    stored as they are: ``FeatureCache.part_source``)."""
    stored, derived = [], {}
    for f in fields:
        if isinstance(f, PartSpec):
            sources, index = cache.part_source(f)
            stored += sources
            if index is not None:
                derived[f.name] = (sources, index)
        else:
            stored.append(f)
    return tuple(dict.fromkeys(stored)), derived


def _assemble(read: dict[str, np.ndarray], names: Sequence[str], derived: dict) -> dict[str, np.ndarray]:
    """The requested fields ``names`` from the stored ones ``read`` (parts gathered from theirs)."""
    out = {}
    for name in names:
        if name in derived:
            sources, index = derived[name]
            out[name] = np.concatenate([read[f] for f in sources], axis=-1)[..., index]
        else:
            out[name] = read[name]
    return out


class WindowSource:
    """Random access to the windows of one split: ``source[i]`` -> dict of arrays for window i.

    ``fields`` name features, or are ``PartSpec`` (the model's parts: read as stored, or gathered from the
    stored part vectors' columns when the cache holds another split)."""

    def __init__(self, cache: FeatureCache, split: str, fields: Sequence[str | PartSpec]):
        cache.require(fields, split)
        self.fields = tuple(f.name if isinstance(f, PartSpec) else f for f in fields)
        self.stored, self.derived = _plan(cache, fields)
        self.index = cache.windows(split)
        self.speakers = np.asarray([s["speaker"] for s in cache.sequences(split)], np.int32)
        self.arrays = {f: cache.array(split, f) for f in self.stored}
        self.kinds = {f: cache.kind(f) for f in self.stored}
        lengths = set(self.index[:, 2].tolist())
        self.fixed_length = len(lengths) == 1

    def __getstate__(self):  # worker processes reopen the memory maps instead of receiving copies of them
        state = dict(self.__dict__)
        state["arrays"] = {f: (a.filename, a.dtype.str, a.shape, a.offset) for f, a in self.arrays.items()}
        return state

    def __setstate__(self, state):
        state["arrays"] = {f: np.memmap(name, dtype=np.dtype(dt), mode="r", shape=tuple(shape), offset=offset)
                           for f, (name, dt, shape, offset) in state["arrays"].items()}
        self.__dict__.update(state)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        seq, start, length = (int(v) for v in self.index[i])
        read = {}
        for f in self.stored:
            arr = self.arrays[f]
            read[f] = np.asarray(arr[i] if self.kinds[f] == "window" else arr[start : start + length])
        return {"speaker": self.speakers[seq], **_assemble(read, self.fields, self.derived)}

    def read(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The windows ``rows`` as a batch: one gather per field from its memory map (a [b, L] frame index
        for per-frame fields), not a Python loop over windows."""
        rows = np.asarray(rows, np.int64)
        if len(rows) == 0:
            return {}
        if not self.fixed_length:
            items = [self[int(r)] for r in rows]
            return {k: np.stack([it[k] for it in items]) for k in items[0]}
        seq, start, length = self.index[rows, 0], self.index[rows, 1], int(self.index[rows[0], 2])
        frames = start[:, None] + np.arange(length)[None]
        read = {}
        for f in self.stored:
            arr = self.arrays[f]
            read[f] = np.asarray(arr[rows] if self.kinds[f] == "window" else arr[frames.ravel()].reshape(len(rows), length, *arr.shape[1:]))
        return {"speaker": self.speakers[seq], **_assemble(read, self.fields, self.derived)}


def _process(process_index, process_count):
    if process_index is None or process_count is None:
        return jax.process_index(), jax.process_count()
    return process_index, process_count


def train_batches(
    cache: FeatureCache | str,
    split: str,
    fields: Sequence[str],
    global_batch_size: int,
    *,
    seed: int = 0,
    num_epochs: int | None = None,
    shuffle: bool = True,
    drop_remainder: bool = True,
    process_index: int | None = None,
    process_count: int | None = None,
    workers: int = 0,
):
    """An iterator (grain ``DatasetIterator``) of this process's slice of each global batch.

    Args:
      cache: a ``FeatureCache`` or its path.
      split: ``train`` or ``val`` (fixed-length windows).
      fields: features to read, e.g. ``("upper", "hands", "lower", "mfcc", "word_ids")``; a ``PartSpec``
        reads that part (``WindowSource``).
      global_batch_size: windows per step over all processes (divisible by the process count).
      seed: shuffle seed; num_epochs: None repeats forever.
      process_index, process_count: default ``jax.process_index()`` / ``jax.process_count()``.
      workers: grain worker processes that read batches (0: a thread of this process).
    """

    cache = FeatureCache(cache) if isinstance(cache, str) else cache
    p, n_proc = _process(process_index, process_count)
    if global_batch_size % n_proc:
        raise DataError(f"global batch size {global_batch_size} is not divisible by the {n_proc} processes")
    local = global_batch_size // n_proc
    source = WindowSource(cache, split, fields)
    if not source.fixed_length:
        raise DataError(f"split {split!r} of {cache.path} has windows of different lengths; batch it with sequences()")
    if len(source) < global_batch_size and drop_remainder:
        raise DataError(f"split {split!r} of {cache.path} has {len(source)} windows, fewer than one batch of {global_batch_size}")
    ds = grain.MapDataset.range(len(source))
    if shuffle:
        ds = ds.shuffle(seed=seed)
    ds = ds.repeat(num_epochs).batch(global_batch_size, drop_remainder=drop_remainder)
    ds = ds.map(lambda rows: source.read(np.asarray(rows)[p * local : (p + 1) * local]))
    it = ds.to_iter_dataset(READ_OPTIONS)
    if workers:
        it = it.mp_prefetch(grain.MultiprocessingOptions(num_workers=workers))
    return iter(it)


def sequences(cache: FeatureCache | str, split: str, fields: Sequence[str | PartSpec]) -> Iterator[tuple[dict, dict[str, np.ndarray]]]:
    """Whole sequences of a split (the test protocol): yields (sequence info, arrays with a batch dim of 1);
    ``fields`` as ``WindowSource`` takes them."""
    cache = FeatureCache(cache) if isinstance(cache, str) else cache
    cache.require(fields, split)
    stored, derived = _plan(cache, fields)
    names = tuple(f.name if isinstance(f, PartSpec) else f for f in fields)
    arrays = {f: cache.array(split, f) for f in stored}
    windows = cache.windows(split)
    for i, info in enumerate(cache.sequences(split)):
        start, n = info["offset"], info["frames"]
        read = {}
        for f in stored:
            if cache.kind(f) == "window":
                rows = np.flatnonzero(windows[:, 0] == i)
                read[f] = np.asarray(arrays[f][rows[:1]])
            else:
                read[f] = np.asarray(arrays[f][start : start + n])[None]
        yield info, {"speaker": np.asarray([info["speaker"]], np.int32), **_assemble(read, names, derived)}
