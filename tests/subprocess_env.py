"""The environment for tests that run magjax in a child process."""

import os


def single_device_env() -> dict:
    """``os.environ`` without conftest's 8 fake CPU devices: a child that needs no sharding (the demo, the
    bench and table scripts) runs as a user's process would, and about 20% faster (the fake devices split
    the CPU's thread pool); ``bench.py parallel`` sets the flag for itself. They share conftest's
    compilation cache."""
    env = dict(os.environ)
    flags = " ".join(f for f in env.pop("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count"))
    if flags:
        env["XLA_FLAGS"] = flags
    return env
