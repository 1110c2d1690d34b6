"""Every module against its torch twin: exactly the checks ``magjax parity`` runs (``magjax.torch_ref.parity``:
one source for the test sizes, the injected draws and the tolerances, 1e-5 single / 1e-4 composite)."""

import pytest

pytest.importorskip("torch")

from magjax.torch_ref import parity  # noqa: E402

pytestmark = pytest.mark.torch
# each compiles and runs several programs (~20-60 s on 2 cores); the sampler's rows stay in the inner loop (the
# window sampler, hinted and guided, DDPM and DDIM, the flow and MeanFlow heads, against MAR's loop in torch)
SLOW = {"vae", "mmag", "train"}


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


def test_gradients_compare_each_leaf_at_its_own_scale():
    """A leaf 1e-7 of the largest, entirely wrong (its sign flipped), fails: against the largest leaf's scale
    its error would be 2e-7 and pass."""
    import numpy as np

    ref = {"big": np.array([100.0, -50.0]), "small": np.array([1e-5, 2e-5])}
    good = {"big": np.array([100.0, -50.0]), "small": np.array([1e-5, 2e-5 * (1 + 1e-6)])}
    bad = {"big": np.array([100.0, -50.0]), "small": -ref["small"]}
    assert parity._compare("g", *parity.leafwise_scaled(good, ref), parity.TOL_COMPOSITE).ok
    assert not parity._compare("g", *parity.leafwise_scaled(bad, ref), parity.TOL_COMPOSITE).ok
    zero = {"big": ref["big"], "small": np.zeros(2)}  # a leaf the reference gives zero is compared at scale 1
    assert parity._compare("g", *parity.leafwise_scaled(zero, zero), parity.TOL_COMPOSITE).ok
