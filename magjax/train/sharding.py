"""Device mesh and shardings: batch on the ``data`` axis; the train state replicated, or sharded over the
same axis (FSDP: ``state_shardings``) (jit + NamedSharding, no pmap).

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
    """Every device holds the whole array."""
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    """Split on the leading (batch) axis over the mesh's ``data`` axis."""
    return NamedSharding(mesh, P("data"))


FSDP_MIN_SIZE = 1024  # arrays with fewer elements stay replicated (biases, norms, scalars)
STATE_SHARDINGS = ("replicated", "fsdp")


def fsdp_spec(shape: tuple[int, ...], n: int, min_size: int = FSDP_MIN_SIZE) -> P:
    """The spec of one state array over ``n`` devices: its largest dimension that divides by ``n`` on
    ``data`` (ties: the first), or replicated when none does or the array is small."""
    if n <= 1 or int(np.prod(shape, dtype=np.int64)) < min_size:
        return P()
    dims = sorted(range(len(shape)), key=lambda d: (-shape[d], d))
    for d in dims:
        if shape[d] % n == 0:
            return P(*([None] * d + ["data"]))
    return P()


def state_shardings(mesh: Mesh, abstract_state, kind: str = "replicated"):
    """Shardings for every leaf of a train-state pytree (shapes from ``jax.eval_shape``). ``kind``:
    ``"replicated"`` (every device holds all of it) or ``"fsdp"`` (params, EMA and optimiser moments
    split over ``data`` by ``fsdp_spec``; the step gathers the params it computes with and XLA
    reduce-scatters the gradients into the state's layout)."""
    if kind not in STATE_SHARDINGS:
        raise ValueError(f"state_sharding must be one of {', '.join(STATE_SHARDINGS)}, got {kind!r}")
    if kind == "replicated":
        return jax.tree.map(lambda _: replicated(mesh), abstract_state)
    return jax.tree.map(lambda x: NamedSharding(mesh, fsdp_spec(tuple(x.shape), mesh.size)), abstract_state)


def micro_sharded(mesh: Mesh) -> NamedSharding:
    """Stacked micro-batches ``[K, B / K, ...]`` (gradient accumulation): rows on ``data``."""
    return NamedSharding(mesh, P(None, "data"))


def global_batch(local: dict, mesh: Mesh) -> dict:
    """This process's rows of a batch -> global jax Arrays sharded on ``data`` (leading axis)."""
    sharding = batch_sharded(mesh)
    return jax.tree.map(lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x)), local)


def initialize_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """``jax.distributed.initialize``; call before any other JAX call. CPU collectives use gloo, so the
    multi-process path also runs on CPU-only machines (it does not affect GPU/TPU backends)."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
