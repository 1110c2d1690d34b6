"""``data``: synthetic corpus generation, BEAT2 reader throughput, the input pipeline (windows/s from the
memory-mapped cache to device-ready batches of the paper-size MMAG fields, with and without grain worker
processes), JAX forward kinematics throughput."""

from __future__ import annotations

import os
import tempfile
import time

from scripts.bench.timing import median_time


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
        rows.append({"benchmark": "synthetic corpus generation",
                     "size": f"{cfg.speakers} spk x {cfg.clips_per_speaker} clips, {minutes:.1f} min",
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
