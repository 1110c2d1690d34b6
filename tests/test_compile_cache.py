"""The magjax command's persistent compilation cache: where it goes, how it is turned off, and that a
second process reads what the first wrote."""

import os
import subprocess
import sys

import pytest

from magjax import cli

CHILD = """
import sys, time
from magjax.compile_cache import enable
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


def test_default_dir_env_override_and_off(tmp_path):
    assert _child(tmp_path)[0] == str(tmp_path / "home" / ".cache" / "magjax" / "xla")
    assert os.listdir(tmp_path / "home" / ".cache" / "magjax" / "xla")  # the program was written
    mine = tmp_path / "mine"
    assert _child(tmp_path, MAGJAX_COMPILE_CACHE=str(mine))[0] == str(mine) and os.listdir(mine)
    assert _child(tmp_path, MAGJAX_COMPILE_CACHE="off")[0] == "None"
    preset = tmp_path / "preset"
    assert _child(tmp_path, JAX_COMPILATION_CACHE_DIR=str(preset))[0] == str(preset)  # a JAX setting is left alone


def test_a_second_process_reads_the_first_ones_programs(tmp_path):
    d = tmp_path / "cache"
    assert _child(tmp_path, MAGJAX_COMPILE_CACHE=str(d))[1] == "0"  # compiled and written
    before = sorted(os.listdir(d))
    assert int(_child(tmp_path, MAGJAX_COMPILE_CACHE=str(d))[1]) >= 1  # read back (each program written is hit)
    assert sorted(os.listdir(d)) == before
    assert _child(tmp_path, MAGJAX_COMPILE_CACHE="off")[1] == "0"


@pytest.mark.parametrize("flag, called", [([], True), (["--no-compile-cache"], False)])
def test_the_cli_turns_it_on_unless_told_not_to(monkeypatch, tmp_path, capsys, flag, called):
    import magjax.compile_cache as cc

    calls = []
    monkeypatch.setattr(cc, "enable", lambda path=None: calls.append(path))
    assert cli.main([*flag, "export", "--format", "bvh", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.bvh")]) == 2
    assert (len(calls) == 1) == called
    assert "missing.npz" in capsys.readouterr().err
