"""The machine's ceilings the other sections compare with, measured in the same run: the float32 GEMM
throughput, the last-level cache size and the memory read bandwidth."""

from __future__ import annotations

import functools
import pathlib

from scripts.bench.timing import median_time


def gemm_ceiling(n: int = 2048) -> float:
    """Measured fp32 GEMM throughput of this machine (GFLOP/s): the best of jax.numpy and numpy on n x n."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    a = np.random.default_rng(0).normal(size=(n, n)).astype(np.float32)
    mm = jax.jit(jnp.matmul)
    mm(a, a).block_until_ready()
    t_jax = median_time(lambda: mm(a, a).block_until_ready(), 5)
    t_np = median_time(lambda: a @ a, 5)
    return 2 * n**3 / min(t_jax, t_np) / 1e9


def last_level_cache_bytes() -> int | None:
    """The size of this CPU's largest cache (Linux sysfs), or None where it cannot be read."""
    import glob

    sizes = []
    for path in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*/size"):
        try:
            text = pathlib.Path(path).read_text().strip().upper()
        except OSError:
            continue
        scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
        sizes.append(int(text.rstrip("KMG")) * scale)
    return max(sizes) if sizes else None


@functools.cache
def read_bandwidth(n_bytes: int, repeats: int = 10) -> float:
    """GB/s of the fastest of three readers (``jnp.sum``, numpy's, torch's when installed: all threads) over
    one float32 buffer of ``n_bytes``, read again and again: from memory where the buffer is well past the
    last-level cache, from cache where it fits."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    flat = np.ones((max(1, n_bytes // 4),), np.float32)
    on_jax = jnp.asarray(flat)
    read = jax.jit(jnp.sum)
    readers = [lambda: read(on_jax).block_until_ready(), lambda: flat.sum()]
    try:
        import torch

        on_torch = torch.from_numpy(flat)
        readers.append(lambda: on_torch.sum())
    except ImportError:
        pass
    best = float("inf")
    for fn in readers:
        fn()
        best = min(best, min(median_time(fn, repeats) for _ in range(3)))
    return flat.nbytes / best / 1e9


def bandwidths(weights_bytes: int) -> dict:
    """Where ``weights_bytes`` of weights are read from on this machine and how fast: the read bandwidth from
    memory (a buffer 8 times the last-level cache, at least 512 MB) and from cache (a buffer of the weights'
    size, at least 4 MB so that a call's overhead does not count, at most half the last-level cache), and
    ``fits`` ("cache" where the weights are at most the last-level cache, else "memory"). ``gb_per_s``: the
    bandwidth a step that reads them every time can reach at best (from cache, the faster of the two)."""
    llc = last_level_cache_bytes()
    memory = read_bandwidth(max(8 * (llc or 0), 512 << 20), repeats=5)
    fits = "cache" if llc and weights_bytes <= llc else "memory"
    half = (llc or 2 << 20) // 2
    cache = read_bandwidth(min(max(weights_bytes, 4 << 20), half) if fits == "cache" else half)
    return {"llc_mb": round(llc / 1e6, 1) if llc else None, "memory_gb_per_s": round(memory, 1), "cache_gb_per_s": round(cache, 1),
            "fits": fits, "gb_per_s": max(cache, memory) if fits == "cache" else memory}
