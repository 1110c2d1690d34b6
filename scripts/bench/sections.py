"""The library's throughput sections, several in one process.

    python -m scripts.bench SECTION [SECTION ...] [--json out.json] [--quick] [--run W --audio F]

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
Paper-size models are built by scripts/bench/models.py (random weights: timings do not depend on them).
"""

from __future__ import annotations

import os
import sys
import time

from scripts.bench.data import bench_data
from scripts.bench.features import bench_features
from scripts.bench.generation import bench_batch, bench_compile_cache, bench_scaling
from scripts.bench.sampling import bench_sampling
from scripts.bench.table3 import bench_table3
from scripts.bench.timing import meta, topic_parser, write_json
from scripts.bench.train import bench_fsdp, bench_parallel, bench_train, bench_train_scaling

SECTIONS = ("data", "features", "table3", "scaling", "compile_cache", "sampling", "batch", "train", "train_scaling", "parallel",
            "fsdp")


def main(argv=None) -> int:
    parser = topic_parser("", __doc__)
    parser.add_argument("sections", nargs="+", metavar="SECTION",
                        choices=SECTIONS,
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
    info = meta(quick=args.quick, section_s=section_s)
    print(f"commit {info['commit']} | {info['machine']} | jax {info['jax']} | seconds per section: {section_s}")
    print("| benchmark | size | value | unit |\n|---|---|---|---|")
    for r in rows:
        extra = "".join(f" {k}={v}" for k, v in r.items() if k not in ("section", "benchmark", "size", "value", "unit"))
        print(f"| {r['benchmark']} | {r['size']} | {r['value']}{extra} | {r['unit']} |")
    write_json(args.json, {"meta": info, "rows": rows})
    return 0
