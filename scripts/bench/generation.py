"""``scaling``, ``compile_cache``, ``batch``: generation through ``magjax.generation`` (wall time and peak RSS
against the audio's length, each in a fresh process; ``magjax generate`` with the persistent compilation cache
off, on and empty; the window sampler's throughput by batch size and 8 files in one batch against one)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from scripts.bench.fixtures import bench_generator, speech_wav
from scripts.bench.hardware import gemm_ceiling
from scripts.bench.sampling import window_gflop
from scripts.bench.timing import median_time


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
