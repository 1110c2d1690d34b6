"""``rows_dense``: a few rows times a pre-packed kernel on the CPU, reading each weight once per call.

A DDPM chain multiplies its slab (1-12 rows) by the same kernels at every one of its steps. XLA:CPU's GEMM
packs the kernel on every call, a second pass over weights that a few rows use once, and runs such products at
3-5x the time one read of the weights takes (BENCHMARKS.md, "Sampling"). ``rows_dense.cc`` takes the kernel
packed once per sampler call (``pack``: column blocks of 32, each block one contiguous stream), keeps a block's
columns times up to 6 rows in registers, and splits the blocks over XLA's intra-op threads.

It is an XLA FFI custom call (``jax.ffi``) compiled from ``rows_dense.cc`` the first time a process needs it,
with the machine's C++ compiler (``$CXX``, else ``c++``/``g++``; ``-O3 -march=native``) against jaxlib's FFI
headers, into ``$MAGJAX_KERNEL_CACHE`` (default ``~/.cache/magjax/kernels``), one file per source, jaxlib,
compiler and CPU (a few seconds, once). Without a compiler, or where the build fails, ``available()`` is
False, one warning says why, and callers use XLA's products (the same numbers up to float rounding).
``MAGJAX_KERNELS=off`` turns it off. CPU and float32 only.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import pathlib
import platform
import shutil
import subprocess
import tempfile
import threading
import warnings

import jax
import jax.numpy as jnp
import jaxlib

SOURCE = pathlib.Path(__file__).with_name("rows_dense.cc")
TARGET = "magjax_rows_dense"
BLOCK = 32  # columns per packed block (rows_dense.cc's kBlock)
MAX_ROWS = 16  # more rows than this: XLA's GEMM (the packing it pays is shared by enough rows)
ENV_OFF, ENV_CACHE = "MAGJAX_KERNELS", "MAGJAX_KERNEL_CACHE"
FLAGS = ("-O3", "-march=native", "-std=c++17", "-shared", "-fPIC")


def cache_dir() -> pathlib.Path:
    """Where built kernels are kept: ``$MAGJAX_KERNEL_CACHE``, else ``$XDG_CACHE_HOME/magjax/kernels`` (default
    ``~/.cache``)."""
    if ENV_CACHE in os.environ:
        return pathlib.Path(os.environ[ENV_CACHE])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base, "magjax", "kernels")


def _compiler() -> str | None:
    return os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")


def _cpu_id() -> str:
    """What ``-march=native`` compiles for: the CPU's model and flags (``/proc/cpuinfo``), else the platform."""
    try:
        lines = pathlib.Path("/proc/cpuinfo").read_text().splitlines()
        return "|".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags", "Features", "CPU part"))}))
    except OSError:
        return platform.processor() or platform.machine()


def library_path(cxx: str) -> pathlib.Path:
    """Where the library built by ``cxx`` for this source, jaxlib and CPU lives (built or not)."""
    version = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=30).stdout
    key = hashlib.sha256("\0".join([SOURCE.read_text(), jaxlib.__version__, version, _cpu_id(), *FLAGS]).encode()).hexdigest()[:16]
    return cache_dir() / f"rows_dense-{key}.so"


def _build(cxx: str) -> pathlib.Path:
    out = library_path(cxx)
    if out.exists():
        return out
    include = jax.ffi.include_dir()
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        part = pathlib.Path(tmp) / out.name
        res = subprocess.run([cxx, *FLAGS, "-isystem", include, str(SOURCE), "-o", str(part)], capture_output=True, text=True,
                             timeout=300)
        if res.returncode != 0:
            raise RuntimeError(f"{cxx} failed: {(res.stderr.strip().splitlines() or ['no output'])[-1]}")
        os.replace(part, out)  # atomic: a concurrent process sees the whole file or none
    return out


@functools.cache
def available() -> bool:
    """Whether the kernel is built and registered with XLA in this process (built on the first call)."""
    if os.environ.get(ENV_OFF, "").strip().lower() in ("off", "0", "false", "no"):
        return False
    cxx = _compiler()
    why = None
    if cxx is None:
        why = "no C++ compiler found (install g++ or set CXX)"
    else:
        try:
            lib = ctypes.cdll.LoadLibrary(str(_build(cxx)))
            jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.MagjaxRowsDense), platform="cpu")
            return True
        except (OSError, RuntimeError, subprocess.SubprocessError, AttributeError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    warnings.warn(f"magjax: the chain kernel is off, XLA's products are used instead ({why}); set {ENV_OFF}=off to "
                  "silence this", RuntimeWarning, stacklevel=2)
    return False


_choice = threading.local()  # per thread: what programs traced in this thread use (None: the kernel where it can)


@contextlib.contextmanager
def chosen(use: bool | None):
    """Inside the block, samplers made in this thread (``resolve(None)``) use the kernel (``True``: where
    ``available()``), XLA's products only (``False``), or what the block around it chose (``None``). Per thread, so
    a sampler made in one thread (an upload's generation) is not changed by another's choice (a benchmark's
    side-by-side run); samplers made before keep what they were made with."""
    before = getattr(_choice, "use", None)
    _choice.use = before if use is None else use
    try:
        yield
    finally:
        _choice.use = before


def disabled():
    """``chosen(False)``: samplers made inside on XLA's products only (a side-by-side benchmark, a test)."""
    return chosen(False)


def active() -> bool:
    """Whether a sampler made now in this thread uses the kernel: the CPU backend, not ``chosen(False)``, and
    ``available()`` (checked last, so a process whose chains run on an accelerator never builds it). Read when a
    sampler is made (``resolve``), never while a program is traced: the choice reaches the program as a static
    argument (``magjax.models.diffloss.chain_weights(head, kernel)``)."""
    return getattr(_choice, "use", None) is not False and jax.default_backend() == "cpu" and available()


def resolve(use: bool | None) -> bool:
    """A sampler's ``chain_kernel`` setting as the static choice it compiles with: None is ``active()``, True is the
    kernel where it can run (the CPU backend, ``available()``), False is XLA's products."""
    if use is None:
        return active()
    return bool(use) and jax.default_backend() == "cpu" and available()


def usable(rows: int, dtype) -> bool:
    """Whether a product of ``rows`` rows in ``dtype`` fits the kernel: 1 .. ``MAX_ROWS`` rows, float32. (One row
    too: XLA's matrix-vector product reads the kernel once when timed alone, but inside the head's step, between
    LayerNorms and modulations, it runs at twice that; ``scripts/bench/xpath.py``.)"""
    return 1 <= rows <= MAX_ROWS and jnp.dtype(dtype) == jnp.float32


def pack(kernel: jax.Array) -> jax.Array:
    """A Dense kernel [in, out] -> [ceil(out / 32), in, 32]: column blocks of 32, zero-padded."""
    n_in, n_out = kernel.shape
    blocks = -(-n_out // BLOCK)
    padded = jnp.pad(kernel, ((0, 0), (0, blocks * BLOCK - n_out)))
    return padded.reshape(n_in, blocks, BLOCK).transpose(1, 0, 2)


def rows_dense(x: jax.Array, packed: jax.Array, bias: jax.Array) -> jax.Array:
    """x [N, in] float32, ``pack(kernel)``, bias [out] -> x @ kernel + bias [N, out] (``usable`` must hold)."""
    call = jax.ffi.ffi_call(TARGET, jax.ShapeDtypeStruct((x.shape[0], bias.shape[0]), jnp.float32), vmap_method="sequential")
    return call(x, packed, bias)
