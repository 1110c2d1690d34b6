"""Batches put on the devices ahead of the step that uses them.

``DevicePrefetch`` keeps ``depth`` batches already handed to the devices (``global_batch``: each process
its own rows, with the batch sharding). JAX dispatches a step asynchronously, so while the devices run
step ``i`` the host reads and transfers batches ``i + 1 .. i + depth``; no thread is needed and the
order is the iterator's. Each batch carries the iterator's state taken right after it was read, so a
checkpoint records the position of the batches the steps consumed, not of those still waiting.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterator
from typing import Any


class DevicePrefetch:
    """Iterate ``(device_batch, data_state)`` pairs from a host iterator with ``get_state()``.

    Args:
      it: host batches (dicts of numpy arrays); ``it.get_state()`` is the position after the last read.
      put: host batch -> device arrays (``lambda b: global_batch(b, mesh)``).
      depth: batches in flight (0: read and transfer each batch when the step asks for it).
    """

    def __init__(self, it, put: Callable[[Any], Any], depth: int = 2):
        if depth < 0:
            raise ValueError(f"prefetch depth must be >= 0, got {depth}")
        self.it, self.put, self.depth = it, put, depth
        self.queue: collections.deque = collections.deque()

    def _read(self) -> bool:
        try:
            local = next(self.it)
        except StopIteration:
            return False
        self.queue.append((self.put(local), self.it.get_state()))
        return True

    def __iter__(self) -> Iterator:
        return self

    def __next__(self):
        while len(self.queue) <= self.depth and self._read():
            pass
        if not self.queue:
            raise StopIteration
        return self.queue.popleft()
