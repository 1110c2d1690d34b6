"""Live gestures (``magjax stream``): latency, keep-up, and what a smaller right context costs.

    python scripts/bench_stream.py --demo demo_out                       # both tables
    python scripts/bench_stream.py --demo demo_out --skip-latency        # the right-context table only
    python scripts/bench_stream.py --run RUN --cache CACHE --evaluator FGD   # another stage-2 run
    python scripts/bench_stream.py --quick --run RUN --cache CACHE --evaluator FGD   # CI smoke run (tiny, short)

Latency: 60 s of synthetic speech pushed at speaking speed (20-ms blocks, ``run_stream(realtime=True)``) through
``GestureStream`` at the default right context, for the demo's tiny stage-2 run (default sampler) and the
paper-size config with random weights (``bench_models``; HuBERT-base features; ``--paper-preset``, default
``live``): frame latency p50 / p95 / max, its algorithmic part (window hop + right context + decode context,
no compute), whether compute kept pace, the compute per window and the features of one live chunk.

Right context: the demo run on its held-out test split, one sample per sequence, for each right context:
the mean per-joint position error against offline generation at the same seed (mm, forward kinematics of
the built-in skeleton), and ``magjax evaluate``'s FGD, BC and wrist-loudness r of the streamed motion.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from run_args import add_run_args, resolve_run  # noqa: E402

CONTEXTS = (0.0, 0.25, 0.5, 1.0, None)  # seconds; None = the offline feature grid


def _name(rc) -> str:
    return "offline grid" if rc is None else f"{rc:g} s"


def latency(gen, label: str, audio: np.ndarray, right_context: float, preset: str = "mar") -> dict:
    from magjax.generation.sampling import PRESETS
    from magjax.generation.stream import GestureStream, run_stream

    st = GestureStream(gen, speaker=0, right_context=right_context, sampler=PRESETS[preset])
    st.warm_up()  # as magjax stream does before the audio starts
    block = 320
    blocks = (audio[i: i + block] for i in range(0, len(audio), block))
    t0 = time.perf_counter()
    frames, rep = run_stream(st, blocks, realtime=True)
    wall = time.perf_counter() - t0
    # compute per window, measured alone on the stream's own features (warm): one WindowEngine.advance of a row
    window = {k: v[None, : st.L] for k, v in gen.features(audio[: 16000 * 4], st.L).items()}
    row = gen.row(st.grid, speaker=0)
    st.engine.advance([row], [window])
    t1 = time.perf_counter()
    for _ in range(3):
        st.engine.advance([row], [window])
    per_window = (time.perf_counter() - t1) / 3
    # the features of one live chunk (a hop of new audio, its left and right context), warm
    f0, f1 = st.grid.chunk(1)
    a, b = f0 - st.grid.left, f1 + st.grid.right
    seg = audio[int(a * 16000 / 30): int(b * 16000 / 30)]
    st.row.features.extract(seg, a, b, f0, f1)
    t1 = time.perf_counter()
    for _ in range(3):
        st.row.features.extract(seg, a, b, f0, f1)
    per_chunk = (time.perf_counter() - t1) / 3
    row = {"model": label, "preset": preset, "right_context_s": right_context, "audio_s": rep.audio_seconds, "frames": rep.frames,
           "p50_s": round(rep.latency_p50, 3), "p95_s": round(rep.latency_p95, 3), "max_s": round(rep.latency_max, 3),
           "algorithmic_mean_s": round(rep.algorithmic_mean, 3), "algorithmic_max_s": round(rep.algorithmic_max, 3),
           "kept_up": rep.kept_up, "max_lag_s": round(rep.max_lag_s, 3), "wall_s": round(wall, 1),
           "window_compute_s": round(per_window, 4), "chunk_features_s": round(per_chunk, 4), "window_hop_s": round(st.hop / 30, 4)}
    print(json.dumps(row), flush=True)
    return row


def right_context_table(run: str, cache: str, evaluator: str, contexts, samples: int = 1, baseline: bool = True) -> list[dict]:
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.data.cache import FeatureCache
    from magjax.eval.evaluate import evaluate
    from magjax.generation.generator import Generator
    from magjax.generation.stream import GestureStream, generate_streamed, run_stream
    from magjax.readers.beat2 import Beat2Corpus

    gen = Generator.load(run)
    fc = FeatureCache(cache)
    corpus = Beat2Corpus(fc.manifest["selection"]["root"])
    test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"]]
    body = default_body_model()
    offline = [gen.generate(s.audio, speaker=s.speaker.index, seed=0) for s in test]
    rows = []
    for rc in contexts:
        errs = []
        for s, ref in zip(test, offline):
            st = GestureStream(gen, speaker=s.speaker.index, seed=0, right_context=rc)
            frames, _ = run_stream(st, (s.audio[i: i + 320] for i in range(0, len(s.audio), 320)))
            ja, jb = joint_positions(body, frames.poses, s.motion.betas), joint_positions(body, ref.poses, s.motion.betas)
            errs.append(float(np.mean(np.linalg.norm(ja - jb, axis=-1))))
        report = evaluate(run, cache, evaluator=evaluator, samples=samples,
                          generate=functools.partial(generate_streamed, right_context=rc))
        m = {r["name"]: r for r in report["rows"]}["MAG (this checkpoint)"]
        row = {"right_context": _name(rc), "joint_error_mm": round(1000 * float(np.mean(errs)), 2), "fgd": m["fgd"], "bc": m["bc"],
               "wrist_loudness_r": m["wrist_loudness_r"]}
        print(json.dumps(row), flush=True)
        rows.append(row)
    if not baseline:
        return rows
    base = evaluate(run, cache, evaluator=evaluator, samples=samples)
    m = {r["name"]: r for r in base["rows"]}
    for name in ("MAG (this checkpoint)", "ground truth"):
        rows.append({"right_context": f"{name}, offline generate" if name.startswith("MAG") else name, "joint_error_mm": 0.0 if name.startswith("MAG") else None,
                     "fgd": m[name]["fgd"], "bc": m[name]["bc"], "wrist_loudness_r": m[name]["wrist_loudness_r"]})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_args(p)
    p.add_argument("--right-context", type=float, default=0.25, help="the latency table's right context (s)")
    p.add_argument("--paper-preset", default="live", help="sampler preset of the paper-size latency row (default live)")
    p.add_argument("--skip-latency", action="store_true")
    p.add_argument("--skip-quality", action="store_true")
    p.add_argument("--json", help="write the rows here too")
    p.add_argument("--quick", action="store_true", help="CI smoke run: tiny only, 4 s, one right context, no offline rows")
    args = p.parse_args(argv)
    run, cache, evaluator = resolve_run(p, args, "give --demo DIR, or --run, --cache and --evaluator")
    out: dict = {}
    if not args.skip_latency:
        from bench import _bench_generator, _speech

        from magjax.generation.generator import Generator

        seconds = 4 if args.quick else 60
        with tempfile.TemporaryDirectory() as tmp:
            audio = _speech(tmp, seconds)
            out["latency"] = [latency(Generator.load(run), "tiny (the demo's run)", audio, args.right_context)]
            if not args.quick:
                _, _, gen, label = _bench_generator("paper", tmp)
                out["latency"].append(latency(gen, label, audio, args.right_context, args.paper_preset))
    if not args.skip_quality:
        out["right_context"] = right_context_table(run, cache, evaluator, (0.25,) if args.quick else CONTEXTS, baseline=not args.quick)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
