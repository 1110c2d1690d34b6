"""magjax.kernels.rows_dense: the CPU chain kernel (an XLA FFI custom call built on first use) against XLA's
products, inside the sampler, and its fallback when it cannot be built or loaded."""

import types
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magjax.kernels import rows_dense
from magjax.models import diffloss
from magjax.models.configs import DiffLossConfig

# the compiler the kernel would build with ($CXX, else c++ / g++): the tests that run it need one; those of its
# switches and fallbacks do not
needs_compiler = pytest.mark.skipif(rows_dense._compiler() is None, reason="no C++ compiler ($CXX, c++, g++): the kernel is off")


@pytest.fixture
def rebuild(monkeypatch):
    """``available()`` decided afresh in the test, and again after it (with the environment restored)."""
    rows_dense.available.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    rows_dense.available.cache_clear()


@needs_compiler
@pytest.mark.parametrize("n,n_in,n_out", [(1, 37, 13), (2, 37, 13), (6, 64, 96), (7, 24, 48), (13, 100, 70), (16, 33, 64), (3, 192, 1024)])
def test_rows_dense_is_the_product(n, n_in, n_out):
    assert rows_dense.available()
    rng = np.random.default_rng(n)
    x, w, b = (rng.standard_normal(s).astype(np.float32) for s in ((n, n_in), (n_in, n_out), (n_out,)))
    ours = np.asarray(jax.jit(lambda x, w, b: rows_dense.rows_dense(x, rows_dense.pack(w), b))(x, w, b))
    ref = x.astype(np.float64) @ w.astype(np.float64) + b
    assert ours.shape == (n, n_out)
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())


def _product():
    return jax.jit(lambda x, w, b: rows_dense.rows_dense(x, rows_dense.pack(w), b))


@needs_compiler
def test_non_finite_values_propagate_as_in_the_product():
    """NaN and +-inf in x or W (0 x inf included) give NaN / +-inf exactly where float64 numpy's product does,
    and the other entries are unchanged."""
    assert rows_dense.available()
    rng = np.random.default_rng(1)
    x, w = rng.standard_normal((5, 40)).astype(np.float32), rng.standard_normal((40, 70)).astype(np.float32)
    b = rng.standard_normal(70).astype(np.float32)
    x[1, 3], x[3, 7], x[2, 5], w[5, 9], w[7, 60] = np.nan, np.inf, 0.0, np.inf, -np.inf  # x[2, 5] = 0 meets w[5, 9] = inf
    ours = np.asarray(_product()(x, w, b))
    with np.errstate(invalid="ignore"):
        ref = x.astype(np.float64) @ w.astype(np.float64) + b
    for test in (np.isnan, np.isposinf, np.isneginf):
        np.testing.assert_array_equal(test(ours), test(ref))
    assert np.isfinite(ref).sum() > 50  # rows 0 and 4 and most of the others stay finite
    np.testing.assert_allclose(ours[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-5, atol=1e-4)


@needs_compiler
@pytest.mark.parametrize("n,n_in,n_out", [(0, 5, 7), (3, 0, 7), (3, 5, 0), (0, 0, 0)])
def test_zero_sizes(n, n_in, n_out):
    """No rows, no inputs (the output is the bias), no outputs: the shapes of the product, no crash."""
    assert rows_dense.available()
    x, w = np.ones((n, n_in), np.float32), np.ones((n_in, n_out), np.float32)
    b = np.arange(n_out, dtype=np.float32)
    ours = np.asarray(_product()(x, w, b))
    assert ours.shape == (n, n_out)
    np.testing.assert_array_equal(ours, np.broadcast_to(b + n_in, (n, n_out)))


@needs_compiler
def test_two_threads_at_once_get_their_own_products():
    """Two threads (the server's upload and live stream) running the kernel at once, 40 calls each on their
    own inputs: every result is its own product."""
    import threading

    assert rows_dense.available()
    f = _product()
    rng = np.random.default_rng(2)
    cases = [tuple(rng.standard_normal(s).astype(np.float32) for s in ((6, 192), (192, 1000), (1000,))) for _ in range(2)]
    refs = [x.astype(np.float64) @ w + b for x, w, b in cases]
    f(*cases[0]).block_until_ready()  # compiled before the threads start
    bad = []

    def work(i):
        for _ in range(40):
            got = np.asarray(f(*cases[i]))
            if not np.allclose(got, refs[i], rtol=1e-5, atol=1e-4):
                bad.append(i)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not bad, bad


def test_pack_blocks_columns_by_32_zero_padded():
    w = jnp.arange(5 * 40, dtype=jnp.float32).reshape(5, 40)
    p = np.asarray(rows_dense.pack(w))
    assert p.shape == (2, 5, 32)
    np.testing.assert_array_equal(p[0], np.asarray(w[:, :32]))
    np.testing.assert_array_equal(p[1, :, :8], np.asarray(w[:, 32:]))
    assert not p[1, :, 8:].any()


@needs_compiler
def test_the_chain_path_with_the_kernel_equals_xla_in_a_scan():
    """``from_modulations_t`` on 1-16 rows: the kernel's numbers are XLA's (up to float rounding), step after
    step of a ``lax.scan`` as in a DDPM chain, and the program holds the custom call."""
    cfg = DiffLossConfig(token_dim=8, cond_dim=16, width=48, depth=2, learn_sigma=True)
    head = diffloss.SimpleMLPAdaLN(cfg)
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal((1, 8)).astype(np.float32)
    params = head.init(jax.random.key(0), x0, np.zeros(1, np.int32), np.zeros((1, 16), np.float32))["params"]
    params = jax.tree.map(lambda p: p + 0.05 * jnp.asarray(rng.standard_normal(p.shape), jnp.float32), params)  # non-zero gates

    def chain(p, x, y, kernel=True):
        mods = head.apply({"params": p}, y, method=diffloss.SimpleMLPAdaLN.modulations)
        w = diffloss.chain_weights(p, kernel)
        return jax.lax.scan(lambda h, _: (jnp.tanh(diffloss.from_modulations_t(w, h, mods)[:, :8]), None), x, None, length=5)[0]

    for n in (1, 5, 9):
        x, y = rng.standard_normal((n, 8)).astype(np.float32), rng.standard_normal((n, 48)).astype(np.float32)
        assert "magjax_rows_dense" in jax.jit(chain).lower(params, x, y).as_text()
        ours = jax.jit(chain)(params, x, y)
        fresh = jax.jit(lambda *a: chain(*a, kernel=False))  # the static choice: XLA's products
        assert "magjax_rows_dense" not in fresh.lower(params, x, y).as_text()
        ref = fresh(params, x, y)
        np.testing.assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-5, atol=1e-6)


@needs_compiler
def test_what_goes_to_the_kernel():
    assert rows_dense.usable(1, jnp.float32) and rows_dense.usable(rows_dense.MAX_ROWS, jnp.float32)
    assert not rows_dense.usable(2, jnp.bfloat16) and not rows_dense.usable(rows_dense.MAX_ROWS + 1, jnp.float32)


def test_off_by_the_environment(rebuild):
    rebuild.setenv("MAGJAX_KERNELS", "off")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not rows_dense.available()


def test_no_compiler_falls_back_with_one_warning(rebuild, tmp_path):
    rebuild.setenv("CXX", str(tmp_path / "no-such-compiler"))
    rebuild.setenv("MAGJAX_KERNEL_CACHE", str(tmp_path / "cache"))
    with pytest.warns(RuntimeWarning, match="chain kernel is off.*no-such-compiler.*MAGJAX_KERNELS=off"):
        assert not rows_dense.available()
    w = diffloss.chain_weights(_tiny_head_params(), rows_dense.resolve(None))
    assert "packed" not in w["input_proj"]  # the sampler's products stay XLA's


@needs_compiler
def test_a_corrupt_cached_library_falls_back(rebuild, tmp_path):
    cache = tmp_path / "cache"
    rebuild.setenv("MAGJAX_KERNEL_CACHE", str(cache))
    built = rows_dense.library_path(rows_dense._compiler())  # the file this process would load
    built.parent.mkdir(parents=True)
    built.write_bytes(b"not a shared object")
    rows_dense.available.cache_clear()
    with pytest.warns(RuntimeWarning, match="chain kernel is off"):
        assert not rows_dense.available()


def _tiny_head_params():
    cfg = DiffLossConfig(token_dim=4, cond_dim=8, width=16, depth=1, learn_sigma=False)
    return diffloss.SimpleMLPAdaLN(cfg).init(jax.random.key(0), np.zeros((1, 4), np.float32), np.zeros(1, np.int32),
                                             np.zeros((1, 8), np.float32))["params"]


@needs_compiler
@pytest.mark.slow  # two sampler compiles; the inner loop has the kernel inside the sampler's parity tests
def test_the_window_sampler_runs_its_chains_on_the_kernel():
    """The tiny window sampler's program calls the kernel (its slabs hold 2+ tokens), and its tokens are those
    of the same sampler on XLA's products."""
    from magjax.generation.sampling import SamplerConfig, make_window_sampler
    from magjax.models.configs import FusionConfig, MMAGConfig
    from magjax.models.mar import MMAG
    from magjax.train.configs import MMAGTrainConfig

    fusion = FusionConfig(width=16, low_dim=3, hubert_dim=0, text=False, heads=2)
    cfg = MMAGConfig(token_dim=4, length=16, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=2,
                     fusion=fusion, diffloss=DiffLossConfig(width=16, depth=1, learn_sigma=False), attn_window=0)
    tcfg = MMAGTrainConfig()  # what the sampler reads of a GestureModel:
    task = types.SimpleNamespace(module=MMAG(cfg), cfg=cfg, diffusion_steps=tcfg.diffusion_steps, schedule=tcfg.schedule)
    rng = np.random.default_rng(0)
    low, seed = rng.normal(size=(1, 16, 3)).astype(np.float32), rng.normal(size=(1, 16, 4)).astype(np.float32)
    spk = np.zeros(1, np.int32)
    params = task.module.init(jax.random.key(0), seed, np.zeros((1, 16), bool), low, None, None, spk, np.zeros(1, bool),
                              method=MMAG.init_all)["params"]
    params = jax.tree.map(lambda p: p + 0.1 * jnp.asarray(rng.standard_normal(p.shape), jnp.float32), params)
    scfg, keys = SamplerConfig(num_iter=3, diffusion_steps="5"), jax.random.key(3)[None]
    sample = make_window_sampler(task, scfg, 2)
    assert "magjax_rows_dense" in sample.lower(params, low, None, None, spk, seed, keys).as_text()
    ours = sample(params, low, None, None, spk, seed, keys)
    with rows_dense.disabled():  # a fresh sampler made without the kernel (a static choice)
        ref = make_window_sampler(task, scfg, 2)(params, low, None, None, spk, seed, keys)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(ref), rtol=1e-4, atol=1e-5)
