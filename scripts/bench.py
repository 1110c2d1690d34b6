"""Benchmarks (results go to BENCHMARKS.md with command, commit and machine; never asserted in tests).

    python scripts/bench.py SECTION [SECTION ...] [--json out.json] [--quick] [--run W --audio F]

Several sections run one after another in one process (their rows carry ``section``); ``parallel`` or
``fsdp`` among them gives the whole process 8 fake CPU devices (the others use the first).

Sections (``--quick``: tiny sizes, what CI runs so the scripts never rot):
  data      synthetic corpus generation, BEAT2 reader throughput, the input pipeline (windows/s from the
            memory-mapped cache to device-ready batches of the paper-size MMAG fields, with and without grain
            worker processes), JAX forward kinematics throughput.
  features  seconds of audio per second for MFCC, onset/amplitude, HuBERT and CLAP (tiny, and the real
            architectures with random weights), and `magjax prepare` on the default synthetic corpus.
  table3    the rows of the paper's Table 3 (VQ-VAE, VAE, MT-, MA-, MTA-VAE) trained at tiny size for the
            same number of steps on the synthetic corpus; reconstruction on its test split.
  scaling   generation wall time and peak RSS for 10, 60 and 300 s of audio from a trained stage-2 run
            (``--run``, e.g. demo_out/runs/mmag; ``--audio`` a wav tiled to each length), each length in a
            fresh process after a 3-s warm-up that compiles; time should grow linearly, memory stay flat.
  compile_cache  ``magjax generate`` on 60 s of speech (``--run``, ``--audio``) in fresh processes: the
            persistent compilation cache off, on and empty, and on in a second process.
  train     MTA-VAE and MMAG train steps at the paper-size configs (random weights, batch 8): magjax's
            jitted step vs the torch reference (eager and torch.compile), compile time, FLOPs from XLA's
            cost analysis and the achieved fraction of the GEMM ceiling measured in the same run.
  train_scaling  magjax's train step time against batch size and window length.
  sampling  60 s of speech -> BEAT2 npz at the paper-size config with the default sampler: first call and
            warm, the split (features, transformer passes, denoiser chains, decoding), one window vs
            the torch reference sampler on the same draws.
  batch     batched generation: window sampler throughput by batch size (1-16; tiny and paper size), and
            8 files of 60 s in one batch against one file alone (both sizes).
  parallel  the data-parallel step on 8 fake CPU devices vs 1 device: numbers and step time.
  fsdp      the MMAG step on 8 fake CPU devices, state replicated vs sharded (FSDP): per-device memory
            from XLA's memory analysis; the FSDP step run (paper size, where the replicated one cannot).
Paper-size models are built by scripts/bench_models.py (random weights: timings do not depend on them).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

TINY_BATCH = 8  # the tiny models' train batch (--quick, and the parallel section, always tiny): the sections share one MMAG step


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_data(quick: bool) -> list[dict]:
    import jax
    import numpy as np

    from magjax.body import default_body_model, forward_kinematics
    from magjax.readers.beat2 import Beat2Corpus
    from magjax.readers.configs import SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus

    rows = []
    cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
    with tempfile.TemporaryDirectory() as tmp:
        t_gen = median_time(lambda: make_synthetic_corpus(os.path.join(tmp, "c"), cfg), 1 if quick else 3)
        minutes = cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60
        rows.append({"benchmark": "synthetic corpus generation", "size": f"{cfg.speakers} spk x {cfg.clips_per_speaker} clips, {minutes:.1f} min",
                     "value": round(t_gen, 3), "unit": "s"})
        corpus = Beat2Corpus(os.path.join(tmp, "c"))
        t_read = median_time(lambda: list(corpus.sequences()), 1 if quick else 3)
        rows.append({"benchmark": "BEAT2 reader, all sequences (npz+wav+TextGrid)", "size": f"{minutes:.1f} min",
                     "value": round(minutes * 60 / t_read, 1), "unit": "s of data / s"})
        rows += bench_input(_input_cache(tmp, os.path.join(tmp, "c"), quick), quick)
    body = default_body_model()
    n = 4096 if quick else 65536
    poses = np.random.default_rng(0).normal(scale=0.5, size=(n, 165)).astype(np.float32)
    fk = jax.jit(forward_kinematics)  # the body model is an argument (a pytree), not a baked-in constant
    t0 = time.perf_counter()
    fk(body, poses).block_until_ready()
    compile_s = time.perf_counter() - t0
    t = median_time(lambda: fk(body, poses).block_until_ready(), 3 if quick else 10)
    rows.append({"benchmark": "forward kinematics (jit, 55 joints)", "size": f"{n} frames",
                 "value": round(n / t / 1e6, 3), "unit": "M frames / s"})
    rows.append({"benchmark": "forward kinematics compile", "size": f"{n} frames", "value": round(compile_s, 2), "unit": "s"})
    return rows


PAPER_FIELDS = ("upper", "hands", "lower", "mfcc", "onset_amp", "hubert", "word_ids")  # what the paper-size MMAG step reads


def _input_cache(tmp: str, corpus: str, quick: bool) -> str:
    """A feature cache of ``corpus`` with the paper-size MMAG field set: motion, MFCC, onset/amplitude and
    word ids from ``magjax prepare``, plus a 768-d per-frame ``hubert`` array (random values: the pipeline
    moves bytes, HuBERT-base's width is what matters; prepare's real HuBERT is timed in ``features``)."""
    import numpy as np

    from magjax.data.cache import FeatureCache, save_json, save_npy
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig

    out = os.path.join(tmp, "cache")
    prepare(Beat2DataConfig(root=corpus), PrepareConfig(features=("motion", "mfcc", "onset_amp", "word_ids")), out, progress=False)
    cache = FeatureCache(out)
    rng = np.random.default_rng(0)
    for split in cache.splits:
        frames = len(cache.array(split, "mfcc"))
        save_npy(os.path.join(out, split, "hubert.npy"), rng.normal(size=(frames, 768)).astype(np.float32))
    manifest = dict(cache.manifest)
    manifest["features"] = dict(manifest["features"], hubert=dict(manifest["features"]["mfcc"], shape=[768], dtype="float32"))
    save_json(os.path.join(out, "manifest.json"), manifest)
    return out


def bench_input(cache_path: str, quick: bool) -> list[dict]:
    """Windows/s from the memory-mapped cache to device-ready batches for ``PAPER_FIELDS`` (the paper
    batch, 120 windows): per-window reads (a Python loop, the reference), the loader's batch gathers on a
    thread and with grain worker processes, and with the transfer to the device (``global_batch``)."""
    import jax
    import numpy as np

    from magjax.data.cache import FeatureCache
    from magjax.data.loader import WindowSource, train_batches
    from magjax.train.sharding import global_batch, make_mesh

    cache = FeatureCache(cache_path)
    src = WindowSource(cache, "train", PAPER_FIELDS)
    batch = min(120, len(src) // 2)  # --quick's corpus has fewer windows than one paper batch
    n_batches = 10 if quick else 100
    mb = sum(v.nbytes for v in src.read(np.arange(batch)).values()) / 2**20
    size = f"batch {batch} x {cache.window} frames, {mb:.1f} MB; {len(src)} windows in the cache"
    rows = []

    def rate(fn, n):
        fn()  # warm (first pages, worker start)
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return n * batch / (time.perf_counter() - t0)

    order = np.random.default_rng(0).permutation(len(src))
    pick = lambda k: order[(k * batch) % (len(src) - batch): (k * batch) % (len(src) - batch) + batch]
    counter = [0]

    def per_window():
        counter[0] += 1
        items = [src[int(i)] for i in pick(counter[0])]
        return {k: np.stack([it[k] for it in items]) for k in items[0]}

    rows.append({"benchmark": "input: per-window reads (Python loop), host", "size": size,
                 "value": round(rate(per_window, max(2, n_batches // 5)), 0), "unit": "windows/s"})
    def gathered():
        counter[0] += 1
        return src.read(pick(counter[0]))

    rows.append({"benchmark": "input: batch gather (WindowSource.read), host", "size": size,
                 "value": round(rate(gathered, n_batches), 0), "unit": "windows/s"})
    mesh = make_mesh(1)
    for workers in (0, 2):  # one loader for both rows (a worker pool starts once)
        it = train_batches(cache, "train", PAPER_FIELDS, batch, seed=1, workers=workers)
        rows.append({"benchmark": f"input: loader, {workers or 'no'} worker processes, host", "size": size,
                     "value": round(rate(lambda: next(it), n_batches), 0), "unit": "windows/s"})
        rows.append({"benchmark": f"input: loader, {workers or 'no'} worker processes, on the device", "size": size,
                     "value": round(rate(lambda: jax.block_until_ready(global_batch(next(it), mesh)), n_batches), 0),
                     "unit": "windows/s", "device": jax.devices()[0].platform})
    return rows


def bench_features(quick: bool) -> list[dict]:
    import numpy as np

    from magjax.data.prepare import prepare
    from magjax.features import audio as afeat
    from magjax.features.clap import ClapEmbedder
    from magjax.features.hubert import HubertFeatures
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.testing.random_models import make_random_clap, make_random_hubert

    rows = []
    seconds = 5 if quick else 60
    audio = (0.1 * np.random.default_rng(0).normal(size=16000 * seconds)).astype(np.float32)
    n = seconds * 30
    afeat.mfcc(audio[:16000], 16000, 30)  # numba warm-up
    afeat.onset_amplitude(audio[:16000], 16000, 30)
    for name, fn in (("MFCC (40)", lambda: afeat.mfcc(audio, 16000, n)),
                     ("onset + amplitude", lambda: afeat.onset_amplitude(audio, 16000, n))):
        t = median_time(fn, 3)
        rows.append({"benchmark": name, "size": f"{seconds} s audio", "value": round(seconds / t, 1), "unit": "s audio / s"})
    sizes = ("tiny",) if quick else ("tiny", "base")
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            path = str(make_random_hubert(os.path.join(tmp, f"hubert_{size}"), size=size))
            for backend, label in (("torch", "torch CPU"), ("flax", "magjax Flax, jit CPU")):
                ext = HubertFeatures(path, backend=backend)
                ext(audio, n)  # warm-up (the Flax backend compiles its bucketed shapes here)
                t = median_time(lambda: ext(audio, n), 1 if size == "base" else 3)
                rows.append({"benchmark": f"HuBERT {size} (random weights, {label})", "size": f"{seconds} s audio, 30 s chunks",
                             "value": round(seconds / t, 2), "unit": "s audio / s"})
            emb = ClapEmbedder(str(make_random_clap(os.path.join(tmp, f"clap_{size}"), ["hello world"] * 20, size=size)))
            clips = [audio[i * 34133 : (i + 1) * 34133] for i in range(min(16, len(audio) // 34133))]
            emb.embed_audio(clips[:1], 16000)
            t = median_time(lambda: emb.embed_audio(clips, 16000), 1 if size == "base" else 3)
            rows.append({"benchmark": f"CLAP audio {size} (random weights, torch CPU)", "size": f"{len(clips)} windows of 64 frames",
                         "value": round(len(clips) * 34133 / 16000 / t, 2), "unit": "s audio / s"})
        cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
        root = os.path.join(tmp, "corpus")
        make_synthetic_corpus(root, cfg)
        t0 = time.perf_counter()
        prepare(Beat2DataConfig(root=root), PrepareConfig(), os.path.join(tmp, "cache"), progress=False)
        minutes = cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60
        rows.append({"benchmark": "magjax prepare (motion, MFCC, onset+amp, word ids), cold", "size": f"{minutes:.1f} min synthetic corpus",
                     "value": round(time.perf_counter() - t0, 2), "unit": "s"})
    return rows


def bench_table3(quick: bool) -> list[dict]:
    from magjax.core.config import load_config, to_dataclass
    from magjax.data.cache import FeatureCache
    from magjax.data.prepare import prepare
    from magjax.models.configs import LossWeights, MTAVAEConfig
    from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.testing.random_models import make_random_clap
    from magjax.train.configs import OptimConfig, TrainConfig
    from magjax.train.loop import train
    from magjax.train.vae_task import MTAVAETask
    from magjax.trained.reconstruction import reconstruction_report

    rows = []
    steps = 20 if quick else 600
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
        make_synthetic_corpus(os.path.join(tmp, "corpus"), cfg)
        clap = make_random_clap(os.path.join(tmp, "clap"), ["synthetic corpus words"] * 20)
        prepare(Beat2DataConfig(root=os.path.join(tmp, "corpus")),
                PrepareConfig(features=("motion", "clap"), clap_model=str(clap), window=32 if quick else 64,
                              stride=16 if quick else 20), os.path.join(tmp, "cache"), progress=False)
        cache = FeatureCache(os.path.join(tmp, "cache"))
        for row in ("vqvae", "vae", "mt_vae", "ma_vae", "mta_vae"):
            c = load_config(f"configs/mtavae_beat2.py:{row},tiny")
            c.train.steps, c.optim.total_steps, c.train.eval_every = steps, steps, 0
            task = MTAVAETask.for_cache(to_dataclass(MTAVAEConfig, c.model), to_dataclass(LossWeights, c.loss), cache)
            t0 = time.perf_counter()
            out = train(task, to_dataclass(OptimConfig, c.optim), to_dataclass(TrainConfig, c.train), cache,
                        os.path.join(tmp, row), progress=False)
            seconds = time.perf_counter() - t0
            rep = reconstruction_report(task.cfg, out["state"].ema_params, cache, "test")
            rows.append({"benchmark": f"Table 3 row {row} (tiny, {steps} steps, batch 16)", "size": f"{minutes_of(cfg):.0f} min synthetic",
                         "value": round(rep["angle_deg"], 3), "unit": "deg/joint (test)",
                         "rec_geodesic": round(rep["geodesic"], 5), "rec_mse": round(rep["rec_mse"], 6),
                         "train_s": round(seconds, 1)})
    return rows


def minutes_of(cfg) -> float:
    return cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60


def bench_compile_cache(quick: bool, run: str, audio: str) -> list[dict]:
    """``magjax generate`` as a user runs it, one fresh process each, on ``seconds`` of speech: with the
    persistent compilation cache off, with it on and empty (the first process), and on again (a second
    process reading what the first wrote). Whole-process wall time, imports and reading the run included."""
    import numpy as np
    import soundfile

    if not run or not os.path.isdir(run):
        raise SystemExit("compile_cache needs --run DIR: a stage-2 workdir (magjax demo writes demo_out/runs/mmag)")
    if not audio or not os.path.exists(audio):
        raise SystemExit("compile_cache needs --audio FILE: a speech wav (tiled to the length)")
    seconds = 5 if quick else 60
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        a, sr = soundfile.read(audio, dtype="float32")
        wav = os.path.join(tmp, "speech.wav")
        soundfile.write(wav, np.tile(a, int(np.ceil(seconds * sr / len(a))))[: seconds * sr], sr, subtype="PCM_16")
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
        env["MAGJAX_COMPILE_CACHE"] = os.path.join(tmp, "xla")
        cmd = ["generate", "--checkpoint", run, "--audio", wav, "--out", os.path.join(tmp, "out.npz"), "--no-progress"]
        runs = (("cache off", ["--no-compile-cache"]), ("first process, empty cache", []), ("second process", []))
        for label, flags in runs[1:] if quick else runs:  # --quick (CI smoke): the same loop, one process fewer
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-m", "magjax", *flags, *cmd], capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            if res.returncode:
                raise SystemExit(res.stderr[-2000:])
            rows.append({"benchmark": f"magjax generate, whole process ({label})", "size": f"{seconds} s audio",
                         "value": round(wall, 2), "unit": "s wall"})
    return rows


_SCALING_CHILD = """
import json, resource, sys, tempfile, time
import numpy as np, soundfile
from magjax.readers.audio import AudioStream
from magjax.generation.generator import Generator
run, src, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
gen = Generator.load(run)
a, sr = soundfile.read(src, dtype="float32")
with tempfile.TemporaryDirectory() as tmp:
    for name, sec in (("warm", 3.0), ("main", seconds)):
        soundfile.write(f"{tmp}/{name}.wav", np.tile(a, int(np.ceil(sec * sr / len(a))))[: int(sec * sr)], sr, subtype="PCM_16")
    s = AudioStream(f"{tmp}/warm.wav")
    gen.generate_blocks(s.blocks(), len(s), speaker=0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    s = AudioStream(f"{tmp}/main.wav")
    t0 = time.perf_counter()
    m = gen.generate_blocks(s.blocks(), len(s), speaker=0)
    wall = time.perf_counter() - t0
print(json.dumps({"wall": wall, "frames": m.num_frames, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "peak_before_mb": before / 1024}))
"""


def bench_scaling(quick: bool, run: str, audio: str) -> list[dict]:
    import subprocess

    if not run or not os.path.isdir(run):
        raise SystemExit("scaling needs --run DIR: a stage-2 workdir (magjax demo writes demo_out/runs/mmag)")
    if not audio or not os.path.exists(audio):
        raise SystemExit("scaling needs --audio FILE: a speech wav to tile to each length")
    rows = []
    for seconds in ((5, 10) if quick else (10, 60, 300)):
        res = subprocess.run([sys.executable, "-c", _SCALING_CHILD, run, audio, str(seconds)], capture_output=True, text=True)
        if res.returncode:
            raise SystemExit(res.stderr[-2000:])
        r = json.loads(res.stdout.strip().splitlines()[-1])
        rows.append({"benchmark": "generation (default sampler, after a 3-s warm-up)", "size": f"{seconds} s audio",
                     "value": round(r["wall"], 2), "unit": "s wall", "rtf": round(seconds / r["wall"], 2),
                     "peak_rss_mb": round(r["peak_rss_mb"]), "peak_rss_after_warmup_mb": round(r["peak_before_mb"])})
    return rows


def gemm_ceiling(n: int = 2048) -> float:
    """Measured fp32 GEMM throughput of this machine (GFLOP/s): the best of jax.numpy and numpy on n x n."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    a = np.random.default_rng(0).normal(size=(n, n)).astype(np.float32)
    mm = jax.jit(jnp.matmul)
    mm(a, a).block_until_ready()
    t_jax = median_time(lambda: mm(a, a).block_until_ready(), 5)
    t_np = median_time(lambda: a @ a, 5)
    return 2 * n**3 / min(t_jax, t_np) / 1e9


def last_level_cache_bytes() -> int | None:
    """The size of this CPU's largest cache (Linux sysfs), or None where it cannot be read."""
    import glob

    sizes = []
    for path in glob.glob("/sys/devices/system/cpu/cpu0/cache/index*/size"):
        try:
            text = open(path).read().strip().upper()
        except OSError:
            continue
        scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
        sizes.append(int(text.rstrip("KMG")) * scale)
    return max(sizes) if sizes else None


@functools.lru_cache(maxsize=None)
def read_bandwidth(n_bytes: int, repeats: int = 10) -> float:
    """GB/s of the fastest of three readers (``jnp.sum``, numpy's, torch's when installed: all threads) over
    one float32 buffer of ``n_bytes``, read again and again: from memory where the buffer is well past the
    last-level cache, from cache where it fits."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    flat = np.ones((max(1, n_bytes // 4),), np.float32)
    on_jax = jnp.asarray(flat)
    read = jax.jit(jnp.sum)
    readers = [lambda: read(on_jax).block_until_ready(), lambda: flat.sum()]
    try:
        import torch

        on_torch = torch.from_numpy(flat)
        readers.append(lambda: on_torch.sum())
    except ImportError:
        pass
    best = float("inf")
    for fn in readers:
        fn()
        best = min(best, min(median_time(fn, repeats) for _ in range(3)))
    return flat.nbytes / best / 1e9


def bandwidths(weights_bytes: int) -> dict:
    """Where ``weights_bytes`` of weights are read from on this machine and how fast: the read bandwidth from
    memory (a buffer 8 times the last-level cache, at least 512 MB) and from cache (a buffer of the weights'
    size, at least 4 MB so that a call's overhead does not count, at most half the last-level cache), and
    ``fits`` ("cache" where the weights are at most the last-level cache, else "memory"). ``gb_per_s``: the
    bandwidth a step that reads them every time can reach at best (from cache, the faster of the two)."""
    llc = last_level_cache_bytes()
    memory = read_bandwidth(max(8 * (llc or 0), 512 << 20), repeats=5)
    fits = "cache" if llc and weights_bytes <= llc else "memory"
    half = (llc or 2 << 20) // 2
    cache = read_bandwidth(min(max(weights_bytes, 4 << 20), half) if fits == "cache" else half)
    return {"llc_mb": round(llc / 1e6, 1) if llc else None, "memory_gb_per_s": round(memory, 1), "cache_gb_per_s": round(cache, 1),
            "fits": fits, "gb_per_s": max(cache, memory) if fits == "cache" else memory}


def _jit_step(task, tx, optim):
    """magjax's train step as the train loop runs it on one device (jit, the state donated)."""
    import jax

    from magjax.train.state import make_step

    return jax.jit(make_step(task.loss, tx, optim.ema_decay), donate_argnums=(0,))


def _jax_step(task, params, optim, batch, frozen, repeats: int):
    """(compile s, step s, model FLOPs per step from XLA's cost analysis) of magjax's jitted train step."""
    import jax

    from magjax.train.optim import make_optimizer
    from magjax.train.state import TrainState

    tx = make_optimizer(optim)
    state = jax.jit(lambda p: TrainState.create(p, tx))(params)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    compiled = _jit_step(task, tx, optim).lower(state, frozen, batch, key).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    holder = [state]

    def one():
        holder[0], m = compiled(holder[0], frozen, batch, key)
        jax.block_until_ready(m["loss"])

    one()
    return compile_s, median_time(one, repeats), float(cost.get("flops", 0.0))


def _torch_step(loss_fn, module, optim, repeats: int, compile_module: bool):
    """(compile s or 0, step s) of a torch AdamW step (magjax.torch_ref.parity's trainer) on ``loss_fn(module)``."""
    import torch

    from magjax.torch_ref.parity import TorchTrainer

    trainer = TorchTrainer(module, optim)
    fn = torch.compile(module) if compile_module else module
    t0 = time.perf_counter()
    trainer.step(0, lambda: loss_fn(fn))
    first = time.perf_counter() - t0
    t = median_time(lambda: trainer.step(1, lambda: loss_fn(fn)), repeats)
    return (first - t if compile_module else 0.0), t


def bench_train(quick: bool) -> list[dict]:
    """Train steps of MTA-VAE and MMAG at the paper-size configs, small batch: magjax's jitted step vs the
    torch reference (eager; torch.compile where it works), with achieved FLOP/s against the GEMM ceiling."""

    import bench_models

    size = "tiny" if quick else "paper"
    batch_size = TINY_BATCH if quick else 8
    repeats = 2 if quick else 5
    ceiling = gemm_ceiling(512 if quick else 2048)
    rows = [{"benchmark": "fp32 GEMM ceiling (best of jnp / numpy matmul)", "size": "512^3" if quick else "2048^3",
             "value": round(ceiling, 1), "unit": "GFLOP/s"}]
    vtask, vparams, voptim = bench_models.stage1(size)
    mtask, mparams, moptim = bench_models.stage2(size, vtask, vparams)
    vb = bench_models.vae_batch(vtask, batch_size)
    mb = bench_models.mmag_batch(mtask, batch_size)
    setups = {"MTA-VAE": (vtask, vparams, voptim, vb, None), "MMAG": (mtask, mparams, moptim, mb, mtask.frozen)}
    for name, (task, params, optim, batch, frozen) in setups.items():
        label = f"{name} {size} ({bench_models.param_count(params) / 1e6:.1f} M params), batch {batch_size} x {bench_models.WINDOW} frames"
        compile_s, t, flops = _jax_step(task, params, optim, batch, frozen, repeats)
        rows.append({"benchmark": f"{name} train step, magjax (jit)", "size": label, "value": round(batch_size / t, 2), "unit": "windows/s",
                     "step_ms": round(1e3 * t, 1), "compile_s": round(compile_s, 1), "gflop_per_step": round(flops / 1e9, 2),
                     "gflops": round(flops / t / 1e9, 1), "of_ceiling": round(flops / t / 1e9 / ceiling, 3)})
        try:
            import torch
        except ImportError:
            rows.append({"benchmark": f"{name} train step, torch reference", "size": label, "value": "skipped", "unit": "no torch"})
            continue
        loss_fn, module = _torch_loss(name, task, params, batch)
        for compiled in (False,) if quick else (False, True):  # --quick (CI smoke) skips torch.compile's ~30 s build
            tag = "torch.compile" if compiled else "eager"
            try:
                c_s, tt = _torch_step(loss_fn, module if not compiled else _torch_loss(name, task, params, batch)[1], optim, repeats, compiled)
            except Exception as exc:  # torch.compile needs a working C++ toolchain; say why when it does not
                rows.append({"benchmark": f"{name} train step, torch reference ({tag})", "size": label, "value": "failed",
                             "unit": f"{type(exc).__name__}: {str(exc).splitlines()[0][:100]}"})
                continue
            rows.append({"benchmark": f"{name} train step, torch reference ({tag})", "size": label, "value": round(batch_size / tt, 2),
                         "unit": "windows/s", "step_ms": round(1e3 * tt, 1), "compile_s": round(c_s, 1), "jax_speedup": round(tt / t, 2),
                         "torch_threads": torch.get_num_threads()})
    return rows


def bench_train_scaling(quick: bool) -> list[dict]:
    """magjax's train step time against batch size and window length (paper-size configs)."""
    import bench_models

    size = "tiny" if quick else "paper"
    # (batch, window frames); --quick: the train section's shape (under a persistent compilation cache, as in the
    # test suite, the two sections then share the compiled steps)
    grid = [(TINY_BATCH, bench_models.WINDOW)] if quick else [(1, 64), (4, 64), (16, 64), (4, 32), (4, 128)]
    rows = []
    vtask, vparams, voptim = bench_models.stage1(size)
    for w in sorted({w for _, w in grid}):
        mtask, mparams, moptim = bench_models.stage2(size, vtask, vparams, window=w)
        for b in [b for b, ww in grid if ww == w]:
            for name, task, params, optim, batch, frozen in (
                    ("MTA-VAE", vtask, vparams, voptim, bench_models.vae_batch(vtask, b, w), None),
                    ("MMAG", mtask, mparams, moptim, bench_models.mmag_batch(mtask, b), mtask.frozen)):
                compile_s, t, flops = _jax_step(task, params, optim, batch, frozen, 3)
                rows.append({"benchmark": f"{name} train step (magjax jit)", "size": f"{size}, batch {b} x {w} frames",
                             "value": round(1e3 * t, 1), "unit": "ms/step", "windows_per_s": round(b / t, 2),
                             "gflops": round(flops / t / 1e9, 1), "compile_s": round(compile_s, 1)})
    return rows


def _torch_loss(name, task, params, batch):
    """(loss_fn(module) -> scalar, torch twin module) of one train step with fresh randomness per call."""
    import jax
    import numpy as np
    import torch

    from magjax.torch_ref.parity import load_twin

    tt = lambda a: torch.from_numpy(np.array(a))
    tb = {k: tt(v) for k, v in batch.items()}
    if name == "MTA-VAE":
        from magjax.torch_ref import motion_vae as tvae

        twin = load_twin(tvae.MTAVAE(task.cfg), params).train()
        kw = dict(parts=task.cfg.parts, weights=task.weights, align_audio=task.cfg.align_audio, align_text=task.cfg.align_text)
        shapes = {p: v.shape for p, v in jax.eval_shape(lambda: task.draws(jax.random.key(0), {p: batch[p] for p in task.cfg.parts})).items()}

        def loss_fn(m):
            noise = {p: torch.randn(s) for p, s in shapes.items()}
            return tvae.mtavae_loss(m({p: tb[p] for p in task.cfg.parts}, noise), tb, **kw)[0]

        return loss_fn, twin
    from magjax.torch_ref import mmag as tmmag
    from magjax.torch_ref import motion_vae as tvae
    from magjax.torch_ref.diffloss import TorchDiffusion

    twin = load_twin(tmmag.MMAG(task.cfg), params).train()
    vae_twin = load_twin(tvae.MTAVAE(task.vae.cfg), task.frozen["vae"])
    diffusion = TorchDiffusion(task.tcfg.diffusion_steps, learn_sigma=task.cfg.diffloss.learn_sigma)
    tb["speaker"] = tb["speaker"].long()
    if "word_ids" in tb:
        tb["word_ids"] = tb["word_ids"].long()
    b, l = batch["speaker"].shape[0], task.cfg.length
    counter = [0]

    def loss_fn(m):
        counter[0] += 1
        d = jax.tree.map(np.asarray, task.draws_of_shape(jax.random.key(counter[0]), b, l))
        d = {k: tt(v) for k, v in d.items()}
        d["t"] = d["t"].long()
        return tmmag.training_loss(m, vae_twin, diffusion, tb, d, parts=task.vae.cfg.parts, latent_scale=task.latent_scale,
                                   latent_shift=task.latent_shift, diffusion_mul=task.tcfg.diffusion_mul)

    return loss_fn, twin


def bench_parallel(quick: bool) -> list[dict]:
    """The data-parallel train step (jit + NamedSharding on a ``data`` mesh): on 8 devices (fake CPU ones
    here: ``--xla_force_host_platform_device_count=8``, set by this section) it must give the numbers of
    the 1-device step; its time is reported per device count (on one CPU the 8 fake devices share the
    same 2 cores, so this is a correctness figure, not a speed-up; GPU figures need an accelerator)."""
    import bench_models
    import jax
    import numpy as np

    from magjax.train.configs import TrainConfig
    from magjax.train.loop import jit_step
    from magjax.train.optim import make_optimizer
    from magjax.train.sharding import batch_sharded, make_mesh, replicated, state_shardings
    from magjax.train.state import TrainState

    # tiny in both modes: 8 fake CPU devices each hold a replica of the paper-size train state (params,
    # EMA, Adam moments: ~1.1 GB) plus activations, which the 24 GB CPU machine cannot hold (killed)
    size = "tiny"
    vtask, vparams, _ = bench_models.stage1(size)
    task, params, optim = bench_models.stage2(size, vtask, vparams)
    batch = bench_models.mmag_batch(task, TINY_BATCH)
    tx = make_optimizer(optim)
    rows, finals = [], {}
    steps = 3
    for n_dev in (1, 8):
        if jax.device_count() < n_dev:
            raise SystemExit(f"parallel needs {n_dev} devices; run it as its own process (bench.py sets the XLA flag)")
        if n_dev == 1:  # the train section's program (its --quick batch is this one)
            state, frozen, b, key = jax.jit(lambda p: TrainState.create(p, tx))(params), task.frozen, batch, jax.random.key(0)
            step = _jit_step(task, tx, optim)
        else:  # the loop's step (jit_step): the fsdp section's replicated program is this one
            mesh = make_mesh(n_dev)
            repl, data = replicated(mesh), batch_sharded(mesh)
            state = jax.jit(lambda p: TrainState.create(p, tx), out_shardings=repl)(params)
            frozen = jax.device_put(task.frozen, repl)
            sh = state_shardings(mesh, jax.eval_shape(lambda s: s, state))
            step = jit_step(task, tx, optim.ema_decay, TrainConfig(batch_size=TINY_BATCH), mesh, sh)
            b = jax.device_put(batch, data)
            key = jax.device_put(jax.random.key(0), repl)
        t0 = time.perf_counter()
        compiled = step.lower(state, frozen, b, key).compile()
        compile_s = time.perf_counter() - t0
        losses, times = [], []
        for _ in range(steps):
            t0 = time.perf_counter()
            state, m = compiled(state, frozen, b, key)
            losses.append(float(m["loss"]))
            times.append(time.perf_counter() - t0)
        finals[n_dev] = (jax.tree.map(np.asarray, state.params), losses)
        rows.append({"benchmark": f"MMAG train step, data-parallel on {n_dev} device(s)", "size": f"{size}, global batch {TINY_BATCH}",
                     "value": round(1e3 * float(np.median(times[1:])), 1), "unit": "ms/step", "compile_s": round(compile_s, 1),
                     "devices": str(jax.devices()[0].platform)})
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(jax.tree.leaves(finals[1][0]), jax.tree.leaves(finals[8][0])))
    loss_rel = max(abs(a - b) / abs(a) for a, b in zip(finals[1][1], finals[8][1]))
    rows.append({"benchmark": f"8-device vs 1-device step: max |params diff| after {steps} steps", "size": f"{size}, lr {optim.lr}",
                 "value": float(f"{diff:.3g}"), "unit": "abs", "loss_max_rel_diff": float(f"{loss_rel:.3g}")})
    return rows


def _memory_row(compiled) -> dict:
    """Per-device bytes of a compiled SPMD program (XLA's memory analysis), in MB."""
    m = compiled.memory_analysis()
    mb = lambda b: round(b / 2**20, 1)
    peak = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
    return {"arguments_mb": mb(m.argument_size_in_bytes), "outputs_mb": mb(m.output_size_in_bytes),
            "temp_mb": mb(m.temp_size_in_bytes), "aliased_mb": mb(m.alias_size_in_bytes), "peak_mb": mb(peak)}


def bench_fsdp(quick: bool) -> list[dict]:
    """The MMAG train step on 8 fake CPU devices with the state replicated and sharded (FSDP,
    ``train.state_sharding=fsdp``): per-device memory from XLA's memory analysis of each compiled step
    (compiled from shapes alone, nothing allocated), then the FSDP step run for real. Paper size: the
    replicated state (8 copies of params, EMA and Adam moments) is what the 24 GB machine cannot hold."""
    import bench_models
    import jax
    import numpy as np

    from magjax.train.configs import TrainConfig
    from magjax.train.loop import jit_step
    from magjax.train.optim import make_optimizer
    from magjax.train.sharding import batch_sharded, make_mesh, replicated, state_shardings
    from magjax.train.state import TrainState

    size = "tiny" if quick else "paper"
    if jax.device_count() < 8:
        raise SystemExit("fsdp needs 8 devices; run it as its own process (bench.py sets the XLA flag)")
    vtask, vparams, _ = bench_models.stage1(size)
    task, params, optim = bench_models.stage2(size, vtask, vparams)
    batch = bench_models.mmag_batch(task, TINY_BATCH)
    tx = make_optimizer(optim)
    mesh = make_mesh(8)
    repl, data = replicated(mesh), batch_sharded(mesh)
    create = lambda p: TrainState.create(p, tx)
    shapes = jax.eval_shape(create, params)
    frozen = jax.device_put(task.frozen, repl)
    b = jax.device_put(batch, data)
    key = jax.device_put(jax.random.key(0), repl)
    state_mb = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes)) / 2**20
    rows, compiled = [], {}
    for kind in ("replicated", "fsdp"):
        sh = state_shardings(mesh, shapes, kind)
        abstract = jax.tree.map(lambda s, d: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=d), shapes, sh)
        t0 = time.perf_counter()
        compiled[kind] = jit_step(task, tx, optim.ema_decay, TrainConfig(batch_size=TINY_BATCH, state_sharding=kind), mesh,
                                  sh).lower(abstract, frozen, b, key).compile()
        rows.append({"benchmark": f"MMAG train step per-device memory, state {kind}", "size": f"{size}, 8 devices, global batch {TINY_BATCH}",
                     "value": _memory_row(compiled[kind])["peak_mb"], "unit": "MB", **_memory_row(compiled[kind]),
                     "state_mb_total": round(state_mb, 1), "compile_s": round(time.perf_counter() - t0, 1)})
    sh = state_shardings(mesh, shapes, "fsdp")
    state = jax.jit(create, out_shardings=sh)(params)
    del params
    times, losses = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        state, m = compiled["fsdp"](state, frozen, b, key)
        losses.append(float(m["loss"]))
        times.append(time.perf_counter() - t0)
    rows.append({"benchmark": "MMAG train step, FSDP state, run", "size": f"{size}, 8 devices, global batch {TINY_BATCH}",
                 "value": round(1e3 * float(np.median(times[1:])), 1), "unit": "ms/step",
                 "losses": [round(x, 4) for x in losses], "finite": bool(np.all(np.isfinite(losses)))})
    return rows


def speech_wav(tmp: str, seconds: float):
    """A synthetic speech recording of ``seconds`` (the synthetic corpus's audio: phrases, accents, pauses)."""
    import soundfile

    from magjax.readers.configs import SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus

    root = os.path.join(tmp, "speech")
    make_synthetic_corpus(root, SyntheticConfig(speakers=1, minutes=3 * seconds / 60, clip_seconds=seconds))
    wav = sorted(os.listdir(os.path.join(root, "wave16k")))[0]
    return soundfile.read(os.path.join(root, "wave16k", wav), dtype="float32")[0]


def bench_generator(size: str, tmp: str):
    """(GestureModel, params, Generator, label) of the ``size`` configs with random weights and a random HuBERT."""
    import bench_models

    from magjax.features.hubert import HubertFeatures
    from magjax.features.text import Vocabulary
    from magjax.generation.generator import Generator
    from magjax.testing.random_models import make_random_hubert

    vtask, vparams, _ = bench_models.stage1(size)
    task, params, _ = bench_models.stage2(size, vtask, vparams)
    hubert = HubertFeatures(str(make_random_hubert(os.path.join(tmp, "hubert"), size="base" if size == "paper" else "tiny")))
    gen = Generator(task.gesture_model(params, vocab=Vocabulary.build([])), hubert)
    return gen.model, params, gen, f"{size} config ({bench_models.param_count(params) / 1e6:.1f} M params)"


def _slab_chain(model, scfg, diffusion, slots: int, noise, k_max: int):
    """``(params, window inputs) -> tokens``: the library's denoiser chain (``sampling.chain``) of one round's
    slab of ``slots`` tokens of one row (the transformer's output at them zero), jitted."""
    import jax
    import jax.numpy as jnp

    from magjax.generation.sampling import chain

    z = jnp.zeros((1, 1, slots, model.cfg.width))
    pos, n_next = jnp.arange(slots)[None], jnp.zeros((1,), jnp.int32)
    return jax.jit(lambda p, w: chain(model, scfg, diffusion, p, w, z, pos, n_next, 0, noise, k_max))


def window_gflop(model, params, scfg, b: int) -> float:
    """GFLOP of the weight products in one window-sampler call of ``b`` rows (2 per multiply-add): every
    round's transformer pass (the encoder over the buffer and the tokens its phase sees, the decoder over
    L + buffer) and its chain over its phase's slab (the adaLN modulations of every step, and each step's
    x path). Attention scores, norms and the fusion block (once per window) are left out: a lower bound."""
    import jax

    from magjax.generation.sampling import sampler_diffusion, sampler_phases
    from magjax.models.diffloss import chain_weights

    count = lambda tree: sum(a.size for a in jax.tree.leaves(tree))
    enc = count({k: v for k, v in params.items() if k.startswith("encoder_blocks_")})
    dec = count({k: v for k, v in params.items() if k.startswith("decoder_blocks_")})
    head = params["head"]
    ada = sum(count(head[k]["adaLN_modulation_1"]) for k in head if k.startswith("res_blocks_")) + count(head["final_layer"]["adaLN_modulation_1"])
    x_path = count(_one_layout(jax.eval_shape(chain_weights, head)))
    l, nb = model.cfg.length, model.cfg.buffer
    steps = sampler_diffusion(model, scfg).num_steps
    per_round = lambda p: enc * (nb + p.seen) + dec * (nb + l) + p.slots * steps * (ada + x_path)
    return 2 * b * sum((p.stop - p.start) * per_round(p) for p in sampler_phases(model, scfg, l, model.seed_frames)) / 1e9


def _one_layout(x_path):
    """``chain_weights`` without the chain kernel's packed copies: the x path's weights once."""
    if isinstance(x_path, dict):
        return {k: _one_layout(v) for k, v in x_path.items() if k != "packed"}
    return [_one_layout(v) for v in x_path] if isinstance(x_path, list) else x_path


def bench_batch(quick: bool) -> list[dict]:
    """Batched generation (``Generator.generate_many``): the window sampler's throughput by batch size at
    the tiny and (without ``--quick``) paper-size configs, and 8 files of 60 s through one batch of 8 against
    one file alone at each size (warm: one file runs once first, and 3-s files compile the batch's window
    program). Default sampler, random weights."""
    import jax
    import numpy as np

    from magjax.generation.generator import Request
    from magjax.generation.sampling import SamplerConfig, make_window_sampler

    scfg = SamplerConfig(num_iter=4, diffusion_steps="10") if quick else SamplerConfig()
    ceiling = gemm_ceiling(512 if quick else 2048)
    rows = [{"benchmark": "fp32 GEMM ceiling (best of jnp / numpy matmul)", "size": "512^3" if quick else "2048^3",
             "value": round(ceiling, 1), "unit": "GFLOP/s"}]
    for size in ("tiny",) if quick else ("tiny", "paper"):
        with tempfile.TemporaryDirectory() as tmp:
            model, params, gen, label = bench_generator(size, tmp)
            label += f", {scfg.num_iter} rounds x {scfg.diffusion_steps} steps"
            l, c, n_seed = model.cfg.length, model.cfg.token_dim, model.seed_frames
            audio = speech_wav(tmp, 5)
            feats = {k: v[:l][None] for k, v in gen.features(audio, l).items()}
            sample = make_window_sampler(model, scfg, n_seed)
            one = None
            for b in (1, 2) if quick else (1, 2, 4, 8, 16):
                low, hub, words = model.audio_text({k: np.repeat(v, b, axis=0) for k, v in feats.items()})
                args = (params, low, hub, words, np.zeros(b, np.int32), np.zeros((b, l, c), np.float32),
                        jax.random.split(jax.random.key(0), b))
                sample(*args).block_until_ready()
                t = median_time(lambda: sample(*args).block_until_ready(), 1 if size == "paper" else 3)
                one = one or t
                gflop = window_gflop(model, params, scfg, b)
                rows.append({"benchmark": "window sampler, one call", "size": f"{label}, batch {b}", "value": round(t, 3),
                             "unit": "s", "windows_per_s": round(b / t, 2), "cost_vs_batch_1": round(t / one, 2),
                             "gflop": round(gflop, 2), "of_ceiling": round(gflop / t / ceiling, 3)})
            seconds = 10 if quick else 60
            a = speech_wav(os.path.join(tmp, "files"), seconds)  # the same recording, a different seed per file
            reqs = [Request([a], len(a), 0, None, i) for i in range(2 if quick else 8)]
            short = [Request([a[:3 * 16000]], 3 * 16000, 0, None, i) for i in range(len(reqs))]  # compiles the same window programs
            gen.generate_many(reqs[:1], sampler=scfg, batch_size=1)  # compiles batch 1 and the features' shapes for this length
            t0 = time.perf_counter()
            gen.generate_many(reqs[:1], sampler=scfg, batch_size=1)
            t_one = time.perf_counter() - t0
            gen.generate_many(short, sampler=scfg, batch_size=len(reqs))
            t0 = time.perf_counter()
            gen.generate_many(reqs, sampler=scfg, batch_size=len(reqs))
            t_all = time.perf_counter() - t0
            rows.append({"benchmark": f"{len(reqs)} files of {seconds} s, one batch of {len(reqs)} (warm)", "size": label,
                         "value": round(t_all, 2), "unit": "s wall", "one_file_s": round(t_one, 2),
                         "vs_one_file": round(t_all / t_one, 2), "vs_files_one_at_a_time": round(t_all / (len(reqs) * t_one), 2)})
    return rows


def chain_floor(head: dict, k: int, steps: int, n_x: int) -> dict:
    """The least time one DDPM chain of ``steps`` steps on ``k`` tokens can take on this machine, as the sampler
    runs it: the time and condition embeddings and every step's adaLN modulations in one pass (their weights
    read once, their multiply-adds on ``steps`` x ``k`` rows), then per step the x path (``n_x`` bytes:
    ``chain_weights``' kernels once, read every step) on k rows and that step's modulations. Bytes are read at
    the bandwidth of where each group fits (``bandwidths``), multiply-adds at ``gemm_ceiling``; the floor is the
    larger of the two times."""
    import jax

    groups = {"x path": 0, "modulations": 0, "time": 0, "condition": 0}
    macs = dict(groups)
    n_bytes = dict(groups)
    mod_width = 0
    for path, a in jax.tree_util.tree_flatten_with_path(head)[0]:
        name = "/".join(str(getattr(p, "key", p)) for p in path)
        group = ("modulations" if "adaLN" in name else "time" if name.startswith("time_embed") else
                 "condition" if name.startswith("cond_embed") else "x path")
        n_bytes[group] += a.size * a.dtype.itemsize
        if a.ndim == 2:
            macs[group] += a.size
        elif group == "modulations":  # a modulation's bias: its output width
            mod_width += a.shape[-1]
    activations = steps * k * mod_width * 4  # every step's modulations: written once, read by their step
    flops = 2 * (steps * k * (macs["x path"] + macs["modulations"]) + steps * macs["time"] + k * macs["condition"])
    once = n_bytes["modulations"] + n_bytes["time"] + n_bytes["condition"]
    bw_x, bw_once, bw_act = bandwidths(n_x), bandwidths(once), bandwidths(activations)
    gb = lambda b: b / 1e9
    t_bytes = steps * gb(n_x) / bw_x["gb_per_s"] + gb(once) / bw_once["gb_per_s"] + 2 * gb(activations) / bw_act["gb_per_s"]
    ceiling = gemm_ceiling()
    t_flops = flops / (ceiling * 1e9)
    return {"s": max(t_bytes, t_flops), "x_path_mb": round(n_x / 1e6, 1), "x_path_from": bw_x["fits"],
            "once_mb": round(once / 1e6, 1), "once_from": bw_once["fits"], "modulations_out_mb": round(activations / 1e6, 1),
            "memory_gb_per_s": bw_x["memory_gb_per_s"], "cache_gb_per_s": bw_x["cache_gb_per_s"], "llc_mb": bw_x["llc_mb"],
            "bytes_floor_ms_per_step": round(1e3 * t_bytes / steps, 3), "gflop_per_step": round(flops / steps / 1e9, 3),
            "compute_floor_ms_per_step": round(1e3 * t_flops / steps, 3), "gemm_ceiling_gflop_per_s": round(ceiling, 1),
            "bound": "bytes" if t_bytes >= t_flops else "compute"}


def bench_sampling(quick: bool) -> list[dict]:
    """60 s of speech to gestures at the paper-size config (random weights) with the default sampler: the
    wall time (cold and warm), its split, and the torch reference sampler on the same windows."""
    import jax
    import numpy as np

    from magjax.generation.generator import parts_to_poses
    from magjax.generation.sampling import (
        SamplerConfig,
        make_window_sampler,
        reveal_slots,
        rows_noise,
        sampler_diffusion,
        sampler_phases,
        transformer_pass,
        window_inputs,
    )
    from magjax.models.diffloss import chain_weights

    size = "tiny" if quick else "paper"
    seconds = 5 if quick else 60
    scfg = SamplerConfig()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        model, params, gen, label = bench_generator(size, tmp)
        label += f", default sampler ({scfg.num_iter} rounds x {scfg.diffusion_steps} DDPM steps)"
        audio = speech_wav(tmp, seconds)
        t0 = time.perf_counter()
        gen.generate(audio, speaker=0, sampler=scfg)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        motion = gen.generate(audio, speaker=0, sampler=scfg)
        warm = time.perf_counter() - t0
        n = motion.num_frames
        rows.append({"benchmark": f"{seconds} s of speech -> BEAT2 npz (Generator.generate), first call", "size": label,
                     "value": round(cold, 2), "unit": "s wall (compiles included)"})
        rows.append({"benchmark": f"{seconds} s of speech -> BEAT2 npz (Generator.generate), warm", "size": label,
                     "value": round(warm, 2), "unit": "s wall", "rtf": round(seconds / warm, 2)})

        # the split: each part timed alone, warm, at the shapes generate uses
        l, c, n_seed = model.cfg.length, model.cfg.token_dim, model.seed_frames
        windows = max(1, int(np.ceil((n - n_seed) / (l - n_seed))))
        feats = gen.features(audio, n)
        t_feat = median_time(lambda: gen.features(audio, n), 1)
        low, hub, words = model.audio_text({k: v[:l][None] for k, v in feats.items()})
        spk = np.zeros(1, np.int32)
        seed_tok = np.zeros((1, l, c), np.float32)
        # the sampler's own pieces (magjax.generation.sampling), each jitted alone on one row's window
        diffusion = sampler_diffusion(model, scfg)
        known, orders = np.arange(l)[None] < n_seed, np.arange(l, dtype=np.int32)[None]
        w, state = jax.jit(lambda p: window_inputs(model, diffusion, p, low, hub, words, spk, seed_tok, orders, known, None,
                                                   scfg.num_iter))(params)
        noise = rows_noise(jax.random.key(0)[None])
        phases = sampler_phases(model, scfg, l, n_seed)
        _, k = reveal_slots(scfg, l - n_seed)
        t_pass = t_chains = 0.0  # one window's transformer passes and chains: each phase's, times its rounds
        for ph in phases:
            one_pass = jax.jit(lambda p, w_, st, ph=ph: transformer_pass(model, scfg, p, w_, st, ph))
            one_pass(params, w, state).block_until_ready()
            t_pass += (ph.stop - ph.start) * median_time(lambda: one_pass(params, w, state).block_until_ready(), 5)
            slab = _slab_chain(model, scfg, diffusion, ph.slots, noise, k)
            slab(params, w).block_until_ready()
            t_chains += (ph.stop - ph.start) * median_time(lambda: slab(params, w).block_until_ready(), 5)
        largest = _slab_chain(model, scfg, diffusion, k, noise, k)  # the largest slab: the step against its floor
        largest(params, w).block_until_ready()
        t_chain = median_time(lambda: largest(params, w).block_until_ready(), 5)
        floor = chain_floor(params["head"], k, diffusion.num_steps, n_x=sum(
            a.size * a.dtype.itemsize for a in jax.tree.leaves(_one_layout(jax.eval_shape(chain_weights, params["head"])))))
        latents = np.zeros((n, c), np.float32)
        parts_to_poses(gen.decode_chunked(latents))
        t_dec = median_time(lambda: parts_to_poses(gen.decode_chunked(latents)), 3)
        sample = make_window_sampler(model, scfg, n_seed)
        key = jax.random.key(0)[None]  # one row, one key
        sample(params, low, hub, words, spk, seed_tok, key).block_until_ready()
        t_window = median_time(lambda: sample(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
        slabs = "/".join(str(ph.slots) for ph in phases)
        split = {"features (MFCC, onsets, HuBERT)": t_feat, f"transformer passes ({windows} windows x {scfg.num_iter})": t_pass * windows,
                 f"denoiser chains ({windows} x {scfg.num_iter} x {diffusion.num_steps} steps, slabs of {slabs} tokens)": t_chains * windows,
                 f"VAE decoding + pose conversion ({n} frames)": t_dec}
        for name, t in split.items():
            rows.append({"benchmark": f"split: {name}", "size": label, "value": round(t, 2), "unit": "s", "share": round(t / warm, 2)})
        one = make_window_sampler(model, dataclasses.replace(scfg, phases=1), n_seed)  # every round at the largest slab
        one(params, low, hub, words, spk, seed_tok, key).block_until_ready()
        t_one = median_time(lambda: one(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
        from magjax.kernels import rows_dense

        kernel = {}
        if rows_dense.available():  # the same sampler traced on XLA's products only (the chain kernel off)
            xla = make_window_sampler(model, scfg, n_seed)
            with rows_dense.disabled():
                xla(params, low, hub, words, spk, seed_tok, key).block_until_ready()
            t_xla = median_time(lambda: xla(params, low, hub, words, spk, seed_tok, key).block_until_ready(), 3)
            kernel = {"xla_products_s": round(t_xla, 3), "vs_xla_products": round(t_xla / t_window, 2)}
        rows.append({"benchmark": "one window (jitted sampler, warm)", "size": label, "value": round(t_window, 3), "unit": "s",
                     "gflop": round(window_gflop(model, params, scfg, 1), 1), "phases": len(sampler_phases(model, scfg, l, n_seed)),
                     "one_phase_s": round(t_one, 3), "one_phase_gflop": round(window_gflop(model, params, dataclasses.replace(scfg, phases=1), 1), 1),
                     "vs_one_phase": round(t_one / t_window, 2), "chain_kernel": rows_dense.available(), **kernel})
        rows.append({"benchmark": f"denoiser step vs its floor (every weight it reads, its multiply-adds), {k} tokens", "size": label,
                     "value": round(1e3 * t_chain / diffusion.num_steps, 3), "unit": "ms per step (modulations included)",
                     "floor_ms": round(1e3 * floor["s"] / diffusion.num_steps, 3), "vs_floor": round(t_chain / floor["s"], 2),
                     **{key: v for key, v in floor.items() if key != "s"}, "chains_floor_s": round(floor["s"] * windows * scfg.num_iter, 1)})
        try:
            import torch

            from magjax.generation.sampling import window_draws
            from magjax.torch_ref import mmag as tref
            from magjax.torch_ref.parity import load_twin
            from magjax.torch_ref.sampling import sample_window
        except ImportError as exc:  # no torch extra (or a sampler without injectable draws)
            rows.append({"benchmark": "torch reference sampler", "size": label, "value": "skipped", "unit": str(exc)[:80]})
            return rows
        twin = load_twin(tref.MMAG(model.cfg), params).eval()
        draws = jax.tree.map(np.asarray, window_draws(model, scfg, n_seed, key))
        tt = lambda a: torch.from_numpy(np.array(a))
        repeats = 3  # as the JAX window's
        t_torch = {}
        for visible in (True, False):  # MAR's encoder (the visible tokens only), and every position key-masked
            run = lambda: sample_window(twin, scfg, n_seed, tt(low), tt(hub), tt(words).long(), tt(spk).long(), tt(seed_tok), draws,
                                        diffusion_steps=model.diffusion_steps, visible_only=visible)
            run()
            t_torch[visible] = median_time(run, repeats)
        rows.append({"benchmark": "one window (torch reference sampler, eager, visible-only encoder as MAR's, same draws)", "size": label,
                     "value": round(t_torch[True], 3), "unit": "s", "repeats": repeats,
                     "jax_speedup": round(t_torch[True] / t_window, 2), "jax_one_phase_speedup": round(t_torch[True] / t_one, 2),
                     "key_masked_encoder_s": round(t_torch[False], 3), "torch_60s_estimate_s": round(t_torch[True] * windows, 1),
                     "torch_threads": torch.get_num_threads()})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sections", nargs="+", metavar="SECTION",
                        choices=("data", "features", "table3", "scaling", "compile_cache", "sampling", "batch", "train",
                                 "train_scaling", "parallel", "fsdp"),
                        help="data, features, table3, scaling, compile_cache, sampling, batch, train, train_scaling, parallel, fsdp "
                        "(one or more)")
    parser.add_argument("--run", default="demo_out/runs/mmag", help="scaling, compile_cache: a stage-2 workdir")
    parser.add_argument("--audio", help="scaling, compile_cache: a speech wav (tiled to each length)")
    parser.add_argument("--json", help="also write the rows as JSON here")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke run)")
    args = parser.parse_args(argv)
    if {"parallel", "fsdp"} & set(args.sections) and "jax" not in sys.modules:  # before JAX starts: 8 host devices
        os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=8"
    benches = {"data": bench_data, "features": bench_features, "table3": bench_table3, "sampling": bench_sampling, "batch": bench_batch,
               "train": bench_train, "train_scaling": bench_train_scaling, "parallel": bench_parallel, "fsdp": bench_fsdp,
               "scaling": lambda quick: bench_scaling(quick, args.run, args.audio),
               "compile_cache": lambda quick: bench_compile_cache(quick, args.run, args.audio)}
    rows, section_s = [], {}
    for section in dict.fromkeys(args.sections):  # in the order given, each once
        t0 = time.perf_counter()
        rows += [{"section": section, **r} for r in benches[section](args.quick)]
        section_s[section] = round(time.perf_counter() - t0, 1)
    import jax

    meta = {"commit": _commit(), "machine": f"{platform.machine()}, {os.cpu_count()} cores, {jax.devices()[0].platform}",
            "python": platform.python_version(), "jax": jax.__version__, "quick": args.quick, "section_s": section_s}
    print(f"commit {meta['commit']} | {meta['machine']} | jax {meta['jax']} | seconds per section: {section_s}")
    print("| benchmark | size | value | unit |\n|---|---|---|---|")
    for r in rows:
        extra = "".join(f" {k}={v}" for k, v in r.items() if k not in ("section", "benchmark", "size", "value", "unit"))
        print(f"| {r['benchmark']} | {r['size']} | {r['value']}{extra} | {r['unit']} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
