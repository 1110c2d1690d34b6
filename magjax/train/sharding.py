"""Device mesh and shardings: batch on the ``data`` axis, params replicated (jit + NamedSharding, no pmap).

Multi-host: call ``initialize_distributed`` first (``jax.distributed``); every process then builds the
same mesh over all global devices and feeds its own slice of the batch (``global_batch``).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P


def make_mesh(num_devices: int | None = None) -> Mesh:
    """1-D ``data`` mesh over the first ``num_devices`` global devices (default: all)."""
    devices = jax.devices()
    if num_devices is not None:
        devices = devices[:num_devices]
    return Mesh(np.asarray(devices), ("data",))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P("data"))


def global_batch(local: dict, mesh: Mesh) -> dict:
    """This process's rows of a batch -> global jax Arrays sharded on ``data`` (leading axis)."""
    sharding = batch_sharded(mesh)
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), local)


def initialize_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """``jax.distributed.initialize``; call before any other JAX call. CPU collectives use gloo, so the
    multi-process path also runs on CPU-only machines (it does not affect GPU/TPU backends)."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
