"""scripts/device_check.py's kernel count: launches of a compiled program, loops counted by their trip counts."""

import importlib.util
import pathlib
import sys

import jax
import jax.numpy as jnp

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
spec = importlib.util.spec_from_file_location("device_check", ROOT / "scripts" / "device_check.py")
device_check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(device_check)


def _launches(f, *args) -> int:
    return device_check.kernel_launches(jax.jit(f).lower(*args).compile().as_text())


def test_loops_count_once_per_trip_and_nest_by_multiplying():
    x = jnp.ones((4, 4))
    scan = lambda n: (lambda x: jax.lax.scan(lambda h, _: (jnp.tanh(h @ h), None), x, None, length=n)[0])
    one, five, ten = _launches(scan(1), x), _launches(scan(5), x), _launches(scan(10), x)
    per_trip = (ten - five) // 5
    assert per_trip >= 2 and ten - five == 5 * per_trip  # a dot and a tanh (and the counter) every trip
    nested = lambda outer: (lambda x: jax.lax.fori_loop(0, outer, lambda i, x: scan(5)(x), x))
    assert _launches(nested(6), x) - _launches(nested(3), x) >= 3 * 5 * per_trip  # 3 more outer trips of 5 inner ones
    assert 1 <= _launches(lambda x: jnp.tanh(x @ x) + 1, x) <= 3 and one < five


def test_a_program_without_kernels_launches_none():
    assert device_check.kernel_launches("") == 0
