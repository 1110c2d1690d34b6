"""Benchmarks (results go to BENCHMARKS.md with command, commit and machine; never asserted in tests).

    python scripts/bench.py data|features [--json out.json] [--quick]

Sections:
  data      synthetic corpus generation, BEAT2 reader throughput, JAX forward kinematics throughput.
  features  seconds of audio per second for MFCC, onset/amplitude, HuBERT and CLAP (tiny, and the real
            architectures with random weights), and `magjax prepare` on the default synthetic corpus.
  table3    the rows of the paper's Table 3 (VQ-VAE, VAE, MT-, MA-, MTA-VAE) trained at tiny size for the
            same number of steps on the synthetic corpus; reconstruction on its test split.
  scaling   generation wall time and peak RSS for 10, 60 and 300 s of audio from a trained stage-2 run
            (``--run``, e.g. demo_out/runs/mmag; ``--audio`` a wav tiled to each length), each length in a
            fresh process after a 3-s warm-up that compiles; time should grow linearly, memory stay flat.
Later sections (train steps, sampling at paper size, data parallel) join as those stages land.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _median_time(fn, repeats):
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
    from magjax.data.beat2 import Beat2Corpus
    from magjax.data.synthetic import SyntheticConfig, make_synthetic_corpus

    rows = []
    cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
    with tempfile.TemporaryDirectory() as tmp:
        t_gen = _median_time(lambda: make_synthetic_corpus(os.path.join(tmp, "c"), cfg), 1 if quick else 3)
        minutes = cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60
        rows.append({"benchmark": "synthetic corpus generation", "size": f"{cfg.speakers} spk x {cfg.clips_per_speaker} clips, {minutes:.1f} min",
                     "value": round(t_gen, 3), "unit": "s"})
        corpus = Beat2Corpus(os.path.join(tmp, "c"))
        t_read = _median_time(lambda: list(corpus.sequences()), 1 if quick else 3)
        rows.append({"benchmark": "BEAT2 reader, all sequences (npz+wav+TextGrid)", "size": f"{minutes:.1f} min",
                     "value": round(minutes * 60 / t_read, 1), "unit": "s of data / s"})
    body = default_body_model()
    n = 4096 if quick else 65536
    poses = np.random.default_rng(0).normal(scale=0.5, size=(n, 165)).astype(np.float32)
    fk = jax.jit(forward_kinematics)  # the body model is an argument (a pytree), not a baked-in constant
    t0 = time.perf_counter()
    fk(body, poses).block_until_ready()
    compile_s = time.perf_counter() - t0
    t = _median_time(lambda: fk(body, poses).block_until_ready(), 3 if quick else 10)
    rows.append({"benchmark": "forward kinematics (jit, 55 joints)", "size": f"{n} frames",
                 "value": round(n / t / 1e6, 3), "unit": "M frames / s"})
    rows.append({"benchmark": "forward kinematics compile", "size": f"{n} frames", "value": round(compile_s, 2), "unit": "s"})
    return rows


def bench_features(quick: bool) -> list[dict]:
    import numpy as np

    from magjax.data.beat2 import Beat2DataConfig
    from magjax.data.prepare import PrepareConfig, prepare
    from magjax.data.synthetic import SyntheticConfig, make_synthetic_corpus
    from magjax.features import audio as afeat
    from magjax.features.clap import ClapEmbedder
    from magjax.features.hubert import HubertFeatures
    from magjax.features.random_models import make_random_clap, make_random_hubert

    rows = []
    seconds = 10 if quick else 60
    audio = (0.1 * np.random.default_rng(0).normal(size=16000 * seconds)).astype(np.float32)
    n = seconds * 30
    afeat.mfcc(audio[:16000], 16000, 30)  # numba warm-up
    afeat.onset_amplitude(audio[:16000], 16000, 30)
    for name, fn in (("MFCC (40)", lambda: afeat.mfcc(audio, 16000, n)),
                     ("onset + amplitude", lambda: afeat.onset_amplitude(audio, 16000, n))):
        t = _median_time(fn, 3)
        rows.append({"benchmark": name, "size": f"{seconds} s audio", "value": round(seconds / t, 1), "unit": "s audio / s"})
    sizes = ("tiny",) if quick else ("tiny", "base")
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            path = str(make_random_hubert(os.path.join(tmp, f"hubert_{size}"), size=size))
            for backend, label in (("torch", "torch CPU"), ("flax", "magjax Flax, jit CPU")):
                ext = HubertFeatures(path, backend=backend)
                ext(audio, n)  # warm-up (the Flax backend compiles its bucketed shapes here)
                t = _median_time(lambda: ext(audio, n), 1 if size == "base" else 3)
                rows.append({"benchmark": f"HuBERT {size} (random weights, {label})", "size": f"{seconds} s audio, 30 s chunks",
                             "value": round(seconds / t, 2), "unit": "s audio / s"})
            emb = ClapEmbedder(str(make_random_clap(os.path.join(tmp, f"clap_{size}"), ["hello world"] * 20, size=size)))
            clips = [audio[i * 34133 : (i + 1) * 34133] for i in range(min(16, len(audio) // 34133))]
            emb.embed_audio(clips[:1], 16000)
            t = _median_time(lambda: emb.embed_audio(clips, 16000), 1 if size == "base" else 3)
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
    from magjax.config import load_config, to_dataclass
    from magjax.data.beat2 import Beat2DataConfig
    from magjax.data.cache import FeatureCache
    from magjax.data.prepare import PrepareConfig, prepare
    from magjax.data.synthetic import SyntheticConfig, make_synthetic_corpus
    from magjax.features.random_models import make_random_clap
    from magjax.models.motion_vae import MTAVAEConfig
    from magjax.models.vae_losses import LossWeights
    from magjax.train.loop import TrainConfig, train
    from magjax.train.optim import OptimConfig
    from magjax.train.vae_task import MTAVAETask, reconstruction_report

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
            rep = reconstruction_report(task, out["state"].ema_params, cache, "test")
            rows.append({"benchmark": f"Table 3 row {row} (tiny, {steps} steps, batch 16)", "size": f"{minutes_of(cfg):.0f} min synthetic",
                         "value": round(rep["angle_deg"], 3), "unit": "deg/joint (test)",
                         "rec_geodesic": round(rep["geodesic"], 5), "rec_mse": round(rep["rec_mse"], 6),
                         "train_s": round(seconds, 1)})
    return rows


def minutes_of(cfg) -> float:
    return cfg.speakers * cfg.clips_per_speaker * cfg.clip_seconds / 60


_SCALING_CHILD = """
import json, resource, sys, tempfile, time
import numpy as np, soundfile
from magjax.data.audio import AudioStream
from magjax.generate import Generator
run, src, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
gen = Generator.load(run)
a, sr = soundfile.read(src, dtype="float32")
with tempfile.TemporaryDirectory() as tmp:
    for name, sec in (("warm", 3.0), ("main", seconds)):
        soundfile.write(f"{tmp}/{name}.wav", np.tile(a, int(np.ceil(sec * sr / len(a))))[: int(sec * sr)], sr, subtype="PCM_16")
    s = AudioStream(f"{tmp}/warm.wav")
    gen.generate_stream(s.blocks(), len(s), speaker=0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    s = AudioStream(f"{tmp}/main.wav")
    t0 = time.perf_counter()
    m = gen.generate_stream(s.blocks(), len(s), speaker=0)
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("section", choices=("data", "features", "table3", "scaling"))
    parser.add_argument("--run", default="demo_out/runs/mmag", help="scaling: a stage-2 workdir")
    parser.add_argument("--audio", help="scaling: a speech wav (tiled to each length)")
    parser.add_argument("--json", help="also write the rows as JSON here")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke run)")
    args = parser.parse_args(argv)
    if args.section == "scaling":
        rows = bench_scaling(args.quick, args.run, args.audio)
    else:
        rows = {"data": bench_data, "features": bench_features, "table3": bench_table3}[args.section](args.quick)
    import jax

    meta = {"commit": _commit(), "machine": f"{platform.machine()}, {os.cpu_count()} cores, {jax.devices()[0].platform}",
            "python": platform.python_version(), "jax": jax.__version__, "quick": args.quick}
    print(f"commit {meta['commit']} | {meta['machine']} | jax {meta['jax']}")
    print("| benchmark | size | value | unit |\n|---|---|---|---|")
    for r in rows:
        extra = "".join(f" {k}={v}" for k, v in r.items() if k not in ("benchmark", "size", "value", "unit"))
        print(f"| {r['benchmark']} | {r['size']} | {r['value']}{extra} | {r['unit']} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
