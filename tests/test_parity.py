"""Every module against its torch twin: exactly the checks ``magjax parity`` runs (``magjax.torch_ref.parity``:
one source for the test sizes, the injected draws and the tolerances, 1e-5 single / 1e-4 composite)."""

import pytest

pytest.importorskip("torch")

from magjax.torch_ref import parity  # noqa: E402

pytestmark = pytest.mark.torch
SLOW = {"vae", "mmag", "sampler", "train"}  # each compiles and runs several programs (~20-60 s on 2 cores)


@pytest.mark.parametrize("module", [pytest.param(m, marks=pytest.mark.slow) if m in SLOW else m for m in parity.CHECKS])
def test_module_matches_its_torch_twin(module):
    rows = parity.CHECKS[module](0)
    assert rows and all(r.tol > 0 or r.max_abs == 0 for r in rows)
    failed = [f"{r.module}: {r.max_abs:.2e} > {r.tol:g}" for r in rows if not r.ok]
    assert not failed, failed


def test_the_comparison_fails_beyond_the_tolerance():
    assert parity._compare("x", [1.0, 2.0], [1.0, 2.0 + 2.9e-5], parity.TOL_SINGLE).ok
    assert not parity._compare("x", [1.0, 2.0], [1.0, 2.0 + 3.1e-5], parity.TOL_SINGLE).ok  # 1e-5 x (1 + |b|)
    assert not parity._compare("x", [1.0, 2.0], [1.0], parity.TOL_SINGLE).ok  # shapes differ
