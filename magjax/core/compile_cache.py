"""JAX's persistent compilation cache for the ``magjax`` command: a program compiled by one process (the
window sampler, a train step, the stage-1 decoders) is read back from disk by the next instead of
compiled again.

Where: ``$MAGJAX_COMPILE_CACHE`` if set (``off`` disables it), else ``$XDG_CACHE_HOME/magjax/xla`` (default
``~/.cache/magjax/xla``). A cache directory already configured for JAX (``JAX_COMPILATION_CACHE_DIR``, or
``jax.config`` set by the caller) is left as it is. Entries are keyed by JAX on the program, the jax and
jaxlib versions, the backend and the compile options, so one directory is safe across upgrades and
machines (a mismatched entry is a miss, never a wrong program); JAX's own thresholds decide what is
written (programs that took at least 1 s to compile).
"""

from __future__ import annotations

import logging
import os

import jax

ENV = "MAGJAX_COMPILE_CACHE"
OFF = ("off", "0", "none", "")

log = logging.getLogger(__name__)


def default_dir() -> str:
    """The cache directory this process would use: ``$MAGJAX_COMPILE_CACHE`` or the user's cache dir."""
    if ENV in os.environ:
        return os.environ[ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "magjax", "xla")


def enable(path: str | None = None) -> str | None:
    """Turn the persistent cache on at ``path`` (default ``default_dir()``); returns the directory in use,
    or None when it is off (``MAGJAX_COMPILE_CACHE=off``) or cannot be created (logged, not fatal)."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    path = default_dir() if path is None else path
    if path.strip().lower() in OFF:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        log.warning("compilation cache off: cannot create %s (%s); set %s to a writable directory", path, exc, ENV)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    return path
