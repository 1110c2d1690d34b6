"""Sequences of many lengths through few compiled shapes: length buckets, padded batches and masks.

A jitted function compiles once per input shape, so running it on each whole sequence of a test split
(BEAT2's has 15 lengths) compiles it 15 times. ``map_sequences`` instead sorts the sequences by length,
stacks them ``batch`` at a time, pads each stack at the end to a multiple of ``step`` frames and passes
a mask [batch, T] with 1 on the real frames; the function must give on real frames what it gives on the
unpadded sequence (the models' ``mask`` arguments do: convolutions see zeros past the end, exactly their
own zero padding, and normalisation statistics skip padded frames). Shapes compiled: ``batch`` x
(multiples of ``step`` up to the longest sequence), whatever the lengths.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import numpy as np


def bucket_length(n: int, step: int) -> int:
    """The smallest multiple of ``step`` that holds ``n`` frames (at least ``step``)."""
    return max(1, -(-int(n) // step)) * step


def pad_stack(arrays: Sequence[np.ndarray], length: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """[T_i, ...] arrays -> ([rows, length, ...] zero-padded at the end, mask [rows, length] float32).

    Rows past ``len(arrays)`` repeat the first array (a real sequence, so no statistic is taken over
    nothing); their outputs are dropped by ``map_sequences``."""
    first = np.asarray(arrays[0])
    out = np.zeros((rows, length) + first.shape[1:], first.dtype)
    mask = np.zeros((rows, length), np.float32)
    for i in range(rows):
        a = np.asarray(arrays[i] if i < len(arrays) else arrays[0])
        out[i, : len(a)] = a
        mask[i, : len(a)] = 1.0
    return out, mask


def map_sequences(fn: Callable, sequences: Sequence, *, batch: int, step: int, out_per_frame: float = 1.0) -> list:
    """``fn(x, mask)`` over sequences of different lengths in padded batches; returns its outputs per sequence.

    Args:
      fn: jitted; x is a pytree like one sequence with each leaf [batch, T, ...] (T a multiple of
        ``step``), mask [batch, T]; returns a pytree of [batch, T * out_per_frame, ...] arrays.
      sequences: pytrees (arrays or dicts of arrays) whose leaves are [T_i, ...], T_i the sequence's length.
      out_per_frame: output rows per input frame (1/16 for the FGD encoder); each sequence's output is cut
        to ``int(T_i * out_per_frame)`` rows.
    Returns a list in the input order of numpy pytrees [T_i * out_per_frame, ...].
    """
    leaves = [jax.tree.leaves(s) for s in sequences]
    treedef = jax.tree.structure(sequences[0]) if sequences else None
    lengths = [len(ls[0]) for ls in leaves]
    order = sorted(range(len(sequences)), key=lambda i: lengths[i])
    results: list = [None] * len(sequences)
    for g in range(0, len(order), batch):
        members = order[g : g + batch]
        length = bucket_length(max(lengths[i] for i in members), step)
        stacked, mask = [], None
        for k in range(len(leaves[members[0]])):
            x, mask = pad_stack([leaves[i][k] for i in members], length, batch)
            stacked.append(x)
        out = fn(jax.tree.unflatten(treedef, stacked), mask)
        out = jax.tree.map(np.asarray, out)
        for row, i in enumerate(members):
            keep = int(lengths[i] * out_per_frame)
            results[i] = jax.tree.map(lambda y, r=row, k=keep: y[r, :k], out)
    return results
