"""Shared fixtures, and how the suite runs JAX (set before jax is imported; subprocesses inherit it):

- 8 fake CPU devices, for the sharding tests;
- XLA:CPU tuned to compile fast, since the suite's programs are tiny and compiling them was most of its
  time: code for AVX2 at most (``--xla_cpu_max_isa=AVX2``: on an AVX-512 host LLVM compiles ~20% faster),
  and, on the jaxlib of constraints.txt (XLA aborts on a flag it does not know), LLVM at -O0 with XLA's
  classic loop emitters (``--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false``):
  a tiny MMAG train step with gradient accumulation compiles in 9 s instead of 35, its code runs slower
  (the trained tiny run: 37 s of steps against 28) and computes the same IEEE arithmetic. Test children
  that change the device count keep these flags (tests/dist_worker.py);
- a persistent compilation cache in a fresh directory per run, so a program that several tests (or a
  test's subprocesses) build again is compiled once. It starts empty: no result depends on an earlier run.
  XLA's cache key holds the client's device topology, so a child process shares entries only while it
  keeps the 8 devices: run children with this environment as it is;
- the CPU chain kernel (``magjax.kernels.rows_dense``) built into a fresh directory per run, shared likewise;
- on an xdist worker, numba's cache (librosa) in a directory of that worker's own, kept across runs.

The suite runs on pytest-xdist workers, one per core up to four (``addopts`` in pyproject.toml; ``-n0``
runs it in this process). They share the compilation cache. ``pytest_collection_modifyitems`` keeps what
shares an expensive fixture on one worker (xdist groups: every user of ``stage2``, the scripts' smoke runs
among them; the other smoke runs, which run in-process one after another; each module with a
module-scoped fixture). xdist hands out the groups first, largest first, then the slow tests, so the two
cores finish together. Every test that uses ``stage2`` (a trained tiny run, ~60 s to build) counts as slow.
"""

import atexit
import dataclasses
import fcntl
import importlib.metadata
import os
import shutil
import tempfile

_XLA_FLAGS = ["--xla_force_host_platform_device_count=8", "--xla_cpu_max_isa=AVX2"]
if importlib.metadata.version("jaxlib").startswith("0.10."):  # the flags below checked against this jaxlib only
    _XLA_FLAGS += ["--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"]
os.environ.setdefault("XLA_FLAGS", " ".join(_XLA_FLAGS))
os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache_dir = tempfile.mkdtemp(prefix="magjax-tests-xla-cache-")
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
    os.environ.update(JAX_COMPILATION_CACHE_DIR=_cache_dir, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                      JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")

if "MAGJAX_KERNEL_CACHE" not in os.environ:  # the chain kernel (magjax.kernels) built once per run, for every worker
    _kernel_dir = tempfile.mkdtemp(prefix="magjax-tests-kernels-")
    atexit.register(shutil.rmtree, _kernel_dir, ignore_errors=True)
    os.environ["MAGJAX_KERNEL_CACHE"] = _kernel_dir

if os.environ.get("PYTEST_XDIST_WORKER") and "NUMBA_CACHE_DIR" not in os.environ:
    # librosa's numba functions cache their machine code beside their sources; two workers compiling and
    # loading the same cache entries at once can crash one of them (a segfault in a cached gufunc). Each worker
    # keeps its own, across runs (librosa's first onset envelope compiles for ~20 s, 2 s from the cache; numba
    # keys entries by source and CPU): one process per directory, held by a lock for the worker's life; a
    # directory another run holds, or none writable, gives a fresh one for this run
    _worker = os.environ["PYTEST_XDIST_WORKER"]
    _numba_dir = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "magjax-tests", "numba", _worker)
    try:
        os.makedirs(_numba_dir, exist_ok=True)
        _numba_lock = open(os.path.join(_numba_dir, ".lock"), "w")  # noqa: SIM115 (held open for the process's life)
        fcntl.flock(_numba_lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        _numba_dir = tempfile.mkdtemp(prefix=f"magjax-tests-numba-{_worker}-")
        atexit.register(shutil.rmtree, _numba_dir, ignore_errors=True)
    os.environ["NUMBA_CACHE_DIR"] = _numba_dir

import importlib.util  # noqa: E402
import pathlib  # noqa: E402

import pytest  # noqa: E402


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        if "stage2" in item.fixturenames:
            item.add_marker(pytest.mark.slow)  # the trained tiny run the fixture builds takes ~60 s
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    for item in items:
        defs = item._fixtureinfo.name2fixturedefs
        if "stage2" in item.fixturenames:
            item.add_marker(pytest.mark.xdist_group("stage2"))
        elif item.module.__name__ == "test_bench_smoke":
            item.add_marker(pytest.mark.xdist_group("smoke"))  # the other scripts' smoke runs: one process for them
        elif any(d[-1].scope == "module" for name, d in defs.items() if name in item.fixturenames):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)  # stable: the slow ones first


def _built_once(tmp_path_factory, name: str, build) -> pathlib.Path:
    """``build(path)`` once per run, whichever xdist worker needs it first (the others wait on a lock and then
    read it): the shared read-only fixtures below cost one build, not one per worker. Outside xdist, in this
    process's own temporary directory."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base  # the run's directory, shared by its workers
    target = root / "shared" / name
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(root / "shared" / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (root / "shared" / f"{name}.done").exists():
            shutil.rmtree(target, ignore_errors=True)  # a build a crashed worker left half done
            build(target)
            (root / "shared" / f"{name}.done").touch()
    return target


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory) -> pathlib.Path:
    """The tiny synthetic corpus (``magjax demo --quick``'s: 2 speakers x 3 clips of 12 s), made once per run. Read-only."""
    from magjax.commands.demo import QUICK_CORPUS
    from magjax.readers.synthetic import make_synthetic_corpus

    return _built_once(tmp_path_factory, "tiny_corpus", lambda root: make_synthetic_corpus(root, QUICK_CORPUS))


@pytest.fixture(scope="session")
def tiny_cache(tiny_corpus, tmp_path_factory) -> pathlib.Path:
    """``magjax prepare``'s default features of the tiny corpus (window 32, stride 16, 13 MFCCs), made once
    per run. Read-only: a test that changes a cache copies it first."""
    from magjax.commands.demo import QUICK_PREPARE
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig

    return _built_once(tmp_path_factory, "tiny_cache",
                       lambda out: prepare(Beat2DataConfig(root=str(tiny_corpus)), QUICK_PREPARE, str(out), progress=False))


@pytest.fixture(scope="session")
def smplx_model_file(tmp_path_factory) -> pathlib.Path:
    from smplx_file import write_synthetic_smplx

    return write_synthetic_smplx(tmp_path_factory.mktemp("smplx_models"))


@pytest.fixture(scope="session")
def stage2(tiny_corpus, tmp_path_factory):
    """Tiny MTA-VAE + MMAG with the full HGAT (MFCC + HuBERT + text), HuBERT a random tiny transformers
    checkpoint; the features come from magjax's Flax HuBERT (the default backend)."""
    from magjax.cli import main
    from magjax.commands.demo import QUICK_PREPARE, QUICK_STEPS
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig

    tmp = tmp_path_factory.mktemp("stage2")
    cache = tmp / "cache"
    features = ("motion", "mfcc", "onset_amp", "word_ids")
    hubert = {}
    if importlib.util.find_spec("transformers") is not None:
        from magjax.testing.random_models import make_random_hubert

        features += ("hubert",)
        hubert = dict(hubert_model=str(make_random_hubert(tmp / "hubert")))
    prepare(Beat2DataConfig(root=str(tiny_corpus)), dataclasses.replace(QUICK_PREPARE, features=features, **hubert),
            str(cache), progress=False)
    common = ["--no-progress", "--config.train.eval_every=0", "--config.train.log_every=5", "--devices", "1"]
    assert main(["train", "vae", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data", str(cache), "--workdir", str(tmp / "vae"),
                 f"--config.train.steps={QUICK_STEPS['vae']}", f"--config.optim.total_steps={QUICK_STEPS['vae']}", *common]) == 0
    assert main(["train", "mmag", "--config", "configs/mag_beat2.py:mag,tiny", "--data", str(cache), "--vae", str(tmp / "vae"),
                 "--workdir", str(tmp / "mmag"), "--config.train.steps=80", "--config.optim.total_steps=80", *common,
                 f"--config.use_hubert={bool(hubert)}"]) == 0
    return tmp



@pytest.fixture(scope="session")
def stage2_evaluator(stage2) -> pathlib.Path:
    """The tiny FGD evaluator (the demo's: ``fgd_evaluator.py:tiny``, 30 steps) trained once on ``stage2``'s cache,
    for every test and smoke run that scores the trained tiny run. Read-only."""
    from magjax.cli import main

    out = stage2 / "fgd"
    assert main(["train", "evaluator", "--config", "configs/fgd_evaluator.py:tiny,steps=30", "--data", str(stage2 / "cache"),
                 "--workdir", str(out), "--no-progress", "--config.train.eval_every=0", "--config.train.log_every=5",
                 "--devices", "1"]) == 0
    return out
