"""The magjax command's persistent compilation cache: where it goes, how it is turned off, and that a
second process reads what the first wrote."""

import os
import subprocess
import sys

import pytest

from magjax import cli

CHILD = """
import sys, time
from magjax.core.compile_cache import enable
print(enable())
import jax, jax.numpy as jnp
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
jax.jit(lambda x: jnp.sin(x) @ x.T + 1.0)(jnp.ones((64, 64))).block_until_ready()
print(len(hits))
"""


def _child(tmp_path, **env):
    base = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE") and k != "MAGJAX_COMPILE_CACHE"}
    base.update(HOME=str(tmp_path / "home"), XDG_CACHE_HOME="", JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0", **env)
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=base, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()


def test_where_the_cache_goes(monkeypatch, tmp_path):
    import jax

    from magjax.core import compile_cache as cc

    monkeypatch.delenv(cc.ENV, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    assert cc.default_dir() == str(tmp_path / ".cache" / "magjax" / "xla")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cc.default_dir() == str(tmp_path / "xdg" / "magjax" / "xla")
    monkeypatch.setenv(cc.ENV, str(tmp_path / "mine"))
    assert cc.default_dir() == str(tmp_path / "mine")
    # a directory JAX is already told about (here: the test suite's own) is left as it is
    assert cc.enable(str(tmp_path / "other")) == jax.config.jax_compilation_cache_dir
    assert not (tmp_path / "other").exists()


@pytest.mark.slow  # three fresh processes, each importing JAX
def test_a_second_process_reads_the_first_ones_programs(tmp_path):
    d = tmp_path / "cache"
    path, hits = _child(tmp_path, MAGJAX_COMPILE_CACHE=str(d))
    assert path == str(d) and hits == "0" and os.listdir(d)  # compiled and written
    before = sorted(os.listdir(d))
    assert int(_child(tmp_path, MAGJAX_COMPILE_CACHE=str(d))[1]) >= 1  # read back (each program written is hit)
    assert sorted(os.listdir(d)) == before
    assert _child(tmp_path, MAGJAX_COMPILE_CACHE="off") == ["None", "0"]


@pytest.mark.parametrize("flag, called", [([], True), (["--no-compile-cache"], False)])
def test_the_cli_turns_it_on_unless_told_not_to(monkeypatch, tmp_path, capsys, flag, called):
    import magjax.core.compile_cache as cc

    calls = []
    monkeypatch.setattr(cc, "enable", lambda path=None: calls.append(path))
    assert cli.main([*flag, "export", "--format", "bvh", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.bvh")]) == 2
    assert (len(calls) == 1) == called
    assert "missing.npz" in capsys.readouterr().err
