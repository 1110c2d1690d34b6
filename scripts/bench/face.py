"""The face's figures: how well stage 2 generates it, and what the fourth part costs.

    python -m scripts.bench face --demo demo_out [--seeds 3]       # quality on the demo's held-out test clips
    python -m scripts.bench face --run RUN --cache CACHE --evaluator EV   # the same for a stage-2 run of yours
    python -m scripts.bench face --cost [--sizes tiny paper]        # sampler time and live latency, body vs body + face
    python -m scripts.bench face --demo demo_out --cost --json face.json

Quality (``--demo``: a ``magjax demo`` output, whose run has the face; or ``--run`` with its cache and evaluator):
``magjax evaluate``'s face columns on the test split with ``--controls``, once per seed (``--seeds``), and the
run's stage 1's reconstruction (the VAE's floor).
Each row is the mean ± standard error over the (sequence, seed) pairs of the face's error in coefficient space
(MSE and LVD over the jaw's axis-angle and the 100 coefficients) and of lip sync (the jaw's opening against the
true audio's loudness): the model, the same model on phrase-shuffled audio and words, random training windows,
the still training mean, stage 1's reconstruction and the ground truth.

Cost (``--cost``): the same configs with random weights, EMAGE's three parts against the ``face`` variants'
four, side by side in one run: one window's sampler time (warm, the median of 5), the time to generate
``--seconds`` of speech (tiny; paper size extrapolated from one window per hop), and live latency through
``GestureStream`` at real time (tiny at ``--tiny-hop``, ``magjax serve``'s 0.5 s, MAR's sampler; paper size at
``--paper-hop`` with ``--preset live``, the setting that keeps up on 2 cores).
"""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np

from scripts.bench.fixtures import bench_generator, speech_wav
from scripts.bench.timing import median_time, meta, topic_parser, write_json

ROWS = ("MAG (this checkpoint)", "same model, audio and words shuffled by phrase", "random training windows (64 frames, strung together)",
        "mean pose (training mean, held still)", "ground truth")
KEYS = ("face_coef_mse", "face_coef_lvd", "lip_sync_r")


def _mean_se(values) -> tuple[float, float]:
    v = np.asarray(values, np.float64)
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


def quality(run: str, cache: str, evaluator: str, seeds: int, sampler=None) -> list[dict]:
    """Per row: mean and SE over (sequence, seed) pairs of each face measure (module docstring), generated with
    ``sampler`` (default MAR's)."""
    from magjax.eval.evaluate import evaluate
    from magjax.trained.load import read_kind

    pairs: dict[str, list[dict]] = {}
    for seed in range(seeds):
        t0 = time.perf_counter()
        report = evaluate(run, cache, evaluator=evaluator, controls=True, seed=seed, sampler=sampler)
        if "face" not in report:
            raise SystemExit(f"bench face: {run} has no face part; train one with the face variants (docs/usage.md, \"The face\")")
        for r in report["rows"]:
            pairs.setdefault(r["name"], []).extend(r["face_per_sequence"])
        print(f"seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    vae = read_kind(run)[1]["config"]["effective"]["vae"]
    floor = evaluate(vae, cache, evaluator=evaluator)["rows"][0]
    pairs["stage 1 reconstruction (the VAE's floor)"] = floor["face_per_sequence"]
    out = []
    for name in ROWS[:-1] + ("stage 1 reconstruction (the VAE's floor)", ROWS[-1]):
        row = {"row": name, "pairs": len(pairs[name])}
        for k in KEYS:
            row[k], row[k + "_se"] = _mean_se([p[k] for p in pairs[name]])
        out.append(row)
        print(json.dumps(row), flush=True)
    return out


def cost(sizes, seconds: float, tiny_hop: float, paper_hop: float, tmp: str) -> list[dict]:
    """Per size and part set: one window's sampler time, generation time for ``seconds`` of speech, live latency."""
    from magjax.generation.sampling import SamplerConfig
    from scripts.bench import stream as bench_stream

    out = []
    audio = speech_wav(tmp, seconds)
    for size in sizes:
        for face in (False, True):
            model, params, gen, label = bench_generator(size, os.path.join(tmp, f"{size}-{face}"), face=face)
            parts = "+".join(model.codec.parts)
            window = {k: v[None, : model.length] for k, v in gen.features(audio[: 16000 * 4], model.length).items()}
            engine, row = gen.engine(SamplerConfig()), gen.row(gen.offline_grid(), speaker=0)
            engine.advance([row], [window])  # compiles
            per_window = median_time(lambda: engine.advance([row], [window]), 5)
            entry = {"size": size, "parts": parts, "token_dim": model.cfg.token_dim, "label": label, "window_s": round(per_window, 4)}
            if size == "tiny":
                t0 = time.perf_counter()
                gen.generate(audio, speaker=0)
                entry["generate_s"] = round(time.perf_counter() - t0, 2)
                entry["speech_s"] = round(len(audio) / 16000, 1)
            hop = tiny_hop if size == "tiny" else paper_hop
            live = bench_stream.latency(gen, label, audio, 0.25, preset="mar" if size == "tiny" else "live", hop=hop)
            keys = ("p50_s", "p95_s", "max_s", "kept_up", "window_compute_s")
            entry.update({"hop_s": hop, "preset": live["preset"], **{k: live[k] for k in keys}})
            out.append(entry)
            print(json.dumps(entry), flush=True)
    return out


def main(argv=None) -> int:
    p = topic_parser("face", __doc__)
    p.add_argument("--demo", help="a magjax demo output folder (its run has the face): the quality rows")
    p.add_argument("--run", help="a stage-2 run with the face (instead of --demo), with --cache and --evaluator")
    p.add_argument("--cache", help="--run's feature cache")
    p.add_argument("--evaluator", help="--run's FGD evaluator (magjax train evaluator)")
    p.add_argument("--seeds", type=int, default=3, help="sampling seeds for the quality rows (default 3)")
    p.add_argument("--preset", choices=("mar", "live", "fast"), default="mar", help="the quality rows' sampler (default mar: MAR's)")
    p.add_argument("--cost", action="store_true", help="the fourth part's cost: sampler time and live latency, body vs body + face")
    p.add_argument("--sizes", nargs="+", default=["tiny", "paper"], choices=("tiny", "paper"), help="--cost: config sizes")
    p.add_argument("--seconds", type=float, default=20.0, help="--cost: seconds of speech generated and streamed (default 20)")
    p.add_argument("--tiny-hop", type=float, default=0.5, help="--cost: the tiny size's live hop in seconds (default 0.5)")
    p.add_argument("--paper-hop", type=float, default=1.5, help="--cost: the paper size's live hop in seconds (default 1.5)")
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    if args.demo:
        args.run, args.cache = os.path.join(args.demo, "runs", "mmag"), os.path.join(args.demo, "cache")
        args.evaluator = os.path.join(args.demo, "runs", "fgd_evaluator")
    if args.run and not (args.cache and args.evaluator):
        p.error("--run needs --cache and --evaluator")
    if not args.run and not args.cost:
        p.error("give --demo DIR (or --run), --cost, or both")
    result = {"meta": meta(script="face")}
    if args.run:
        from magjax.generation.sampling import PRESETS

        result["quality"] = quality(args.run, args.cache, args.evaluator, args.seeds, PRESETS[args.preset])
    if args.cost:
        with tempfile.TemporaryDirectory() as tmp:
            result["cost"] = cost(args.sizes, args.seconds, args.tiny_hop, args.paper_hop, tmp)
    write_json(args.json, result)
    return 0
