"""scripts/bench/device.py's kernel count: launches of a compiled program, loops counted by their trip counts."""

import jax
import jax.numpy as jnp

from scripts.bench import device as device_check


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


HLO = """HloModule m, entry_computation_layout={(f32[4]{0})->f32[4]{0}}

%fused (x: f32[4]) -> f32[4] {
  %x = f32[4]{0} parameter(0)
  ROOT %t = f32[4]{0} tanh(%x)
}

%cond (c: (s32[], f32[4])) -> pred[] {
  %c = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%c), index=0
  %n = s32[] constant(7)
  ROOT %lt = pred[] compare(%i, %n), direction=LT
}

%body (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%p), index=0
  %x = f32[4]{0} get-tuple-element(%p), index=1
  %one = s32[] constant(1)
  %j = s32[] add(%i, %one)
  %y = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused, metadata={op_name="jit(f)/tanh(x)"}
  ROOT %r = (s32[], f32[4]{0}) tuple(%j, %y)
}

%cheap (a: f32[4]) -> f32[4] {
  %a = f32[4]{0} parameter(0)
  ROOT %b = f32[4]{0} negate(%a)
}

%dear (a: f32[4]) -> f32[4] {
  %a = f32[4]{0} parameter(0)
  %b = f32[4]{0} negate(%a)
  %c = f32[4]{0} exponential(%b)
  ROOT %d = f32[4]{0} copy(%c)
}

ENTRY %main (x: f32[4]) -> f32[4] {
  %x = f32[4]{0} parameter(0)
  %zero = s32[] constant(0)
  %first = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused
  %init = (s32[], f32[4]{0}) tuple(%zero, %first)
  %loop = (s32[], f32[4]{0}) while(%init), condition=%cond, body=%body, backend_config={"known_trip_count":{"n":"7"}}
  %out = f32[4]{0} get-tuple-element(%loop), index=1
  %pred = pred[] constant(true)
  %pick = f32[4]{0} conditional(%pred, %out, %out), branch_computations={%cheap, %dear}
  ROOT %gemm = f32[4]{0} custom-call(%pick), custom_call_target="__cublas$gemm"
}
"""


def test_a_written_program_counts_as_read_by_hand():
    """The entry's fusion (1) + 7 trips of the body's add and fusion and the condition's compare (21) + the
    costlier branch (3) + the custom call (1); parameters, constants, tuples and control flow launch nothing."""
    assert device_check.kernel_launches(HLO) == 26
    no_trips = HLO.replace(', backend_config={"known_trip_count":{"n":"7"}}', "")
    assert device_check.kernel_launches(no_trips) == 1 + 3 + 3 + 1  # an unknown trip count counts once
    only_data = "ENTRY %main (x: f32[4]) -> (f32[4]) {\n  %x = f32[4]{0} parameter(0)\n  ROOT %t = (f32[4]{0}) tuple(%x)\n}\n"
    assert device_check.kernel_launches(only_data) == 0
