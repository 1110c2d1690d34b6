"""Live gestures (``magjax stream``): latency, keep-up, and what a smaller right context costs.

    python -m scripts.bench stream --demo demo_out                       # both tables
    python -m scripts.bench stream --demo demo_out --skip-latency        # the right-context table only
    python -m scripts.bench stream --run RUN --cache CACHE --evaluator FGD   # another stage-2 run
    python -m scripts.bench stream --quick --run RUN --cache CACHE --evaluator FGD   # CI smoke run (tiny, short)
    python -m scripts.bench stream --demo demo_out --hops 'causal=W1' 'causal, spans=W2' --stage1 causal=V   # the hop table

Latency: 60 s of synthetic speech pushed at speaking speed (20-ms blocks, ``run_stream(realtime=True)``) through
``GestureStream`` at the default right context, for the demo's tiny stage-2 run (default sampler) and the
paper-size config with random weights (``bench_models``; HuBERT-base features; ``--paper-preset``, default
``live``; ``fast`` times the config's flow-matching head): frame latency p50 / p95 / max, its algorithmic part (window hop, right context
and decode context, no compute), whether compute kept pace, the compute per window and the features of one live chunk.

Hops (``--hops``): each given stage-2 run at each hop, right context 0: latency of paced speech, compute per
second of speech, quality of the streamed test split (FGD, BC gap over the phrase-shuffled control, wrist-loudness
r) and seam speed (``hop_table``); ``--stage1`` adds those stage-1 runs' reconstruction error.

Right context: the demo run on its held-out test split, one sample per sequence, for each right context:
the mean per-joint position error against offline generation at the same seed (mm, forward kinematics of
the built-in skeleton), and ``magjax evaluate``'s FGD, BC and wrist-loudness r of the streamed motion.
"""

from __future__ import annotations

import functools
import json
import tempfile
import time

import numpy as np

from magjax.core.live import LIVE
from scripts.bench.fixtures import add_run_args, live_config, resolve_run
from scripts.bench.timing import topic_parser, write_json

CONTEXTS = (0.0, 0.25, 0.5, 1.0, None)  # seconds; None = the offline feature grid


def _name(rc) -> str:
    return "offline grid" if rc is None else f"{rc:g} s"


def latency(gen, label: str, audio: np.ndarray, right_context: float, preset: str = "mar", hop: float | None = None,
            hubert_context: float | None = LIVE.hubert_context) -> dict:
    from magjax.generation.sampling import PRESETS
    from magjax.generation.stream import GestureStream, run_stream

    st = GestureStream(gen, speaker=0, sampler=PRESETS[preset], live=live_config(right_context, hop, hubert_context))
    st.warm_up()  # as magjax stream does before the audio starts
    block = 320
    blocks = (audio[i: i + block] for i in range(0, len(audio), block))
    t0 = time.perf_counter()
    frames, rep = run_stream(st, blocks, realtime=True)
    wall = time.perf_counter() - t0
    # compute per window, measured alone on the stream's own features (warm): one WindowEngine.advance of a row
    window = {k: v[None, : st.length] for k, v in gen.features(audio[: 16000 * 4], st.length).items()}
    row = gen.row(st.grid, speaker=0)
    st.engine.advance([row], [window])
    t1 = time.perf_counter()
    for _ in range(3):
        st.engine.advance([row], [window])
    per_window = (time.perf_counter() - t1) / 3
    # the features of one live chunk (a hop of new audio, its left and right context), warm: the median chunk of a
    # fresh chunker of the stream's layout over the recording (its LiveHubert sees the chunks in order, as the stream's)
    chunker, times = gen.chunker(st.grid, hubert_context=st.hubert_context), []
    extract = chunker.extract

    def timed(*a):
        t1 = time.perf_counter()
        out = extract(*a)
        times.append(time.perf_counter() - t1)
        return out

    chunker.extract = timed
    chunker.end(rep.frames, len(audio))
    chunker.push(audio)
    chunker.chunks()
    per_chunk = float(np.median(times[2:] or times))
    row = {"model": label, "preset": preset, "right_context_s": right_context, "hubert_context_s": hubert_context,
           "audio_s": rep.audio_seconds, "frames": rep.frames,
           "p50_s": round(rep.latency_p50, 3), "p95_s": round(rep.latency_p95, 3), "max_s": round(rep.latency_max, 3),
           "algorithmic_mean_s": round(rep.algorithmic_mean, 3), "algorithmic_max_s": round(rep.algorithmic_max, 3),
           "kept_up": rep.kept_up, "max_lag_s": round(rep.max_lag_s, 3), "wall_s": round(wall, 1),
           "window_compute_s": round(per_window, 4), "chunk_features_s": round(per_chunk, 4), "window_hop_s": round(st.hop / 30, 4)}
    print(json.dumps(row), flush=True)
    return row


def right_context_table(run: str, cache: str, evaluator: str, contexts, samples: int = 1, baseline: bool = True,
                        sampler=None) -> list[dict]:
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.data.cache import FeatureCache
    from magjax.eval.evaluate import evaluate
    from magjax.generation.generator import Generator
    from magjax.generation.sampling import SamplerConfig
    from magjax.generation.stream import GestureStream, generate_live, run_stream
    from magjax.readers.beat2 import Beat2Corpus

    gen = Generator.load(run)
    fc = FeatureCache(cache)
    corpus = Beat2Corpus(fc.manifest["selection"]["root"])
    test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"]]
    body = default_body_model()
    offline = [gen.generate(s.audio, speaker=s.speaker.index, seed=0, sampler=sampler or SamplerConfig()) for s in test]
    rows = []
    for rc in contexts:
        errs = []
        for s, ref in zip(test, offline, strict=True):
            st = GestureStream(gen, speaker=s.speaker.index, seed=0, sampler=sampler or SamplerConfig(), live=live_config(rc))
            frames, _ = run_stream(st, (s.audio[i: i + 320] for i in range(0, len(s.audio), 320)))
            ja, jb = joint_positions(body, frames.poses, s.motion.betas), joint_positions(body, ref.poses, s.motion.betas)
            errs.append(float(np.mean(np.linalg.norm(ja - jb, axis=-1))))
        report = evaluate(run, cache, evaluator=evaluator, samples=samples, sampler=sampler,
                          generate=functools.partial(generate_live, live=live_config(rc)))
        m = {r["name"]: r for r in report["rows"]}["MAG (this checkpoint)"]
        row = {"right_context": _name(rc), "joint_error_mm": round(1000 * float(np.mean(errs)), 2), "fgd": m["fgd"], "bc": m["bc"],
               "wrist_loudness_r": m["wrist_loudness_r"]}
        print(json.dumps(row), flush=True)
        rows.append(row)
    if not baseline:
        return rows
    base = evaluate(run, cache, evaluator=evaluator, samples=samples, sampler=sampler)
    m = {r["name"]: r for r in base["rows"]}
    for name in ("MAG (this checkpoint)", "ground truth"):
        rows.append({"right_context": f"{name}, offline generate" if name.startswith("MAG") else name,
                     "joint_error_mm": 0.0 if name.startswith("MAG") else None,
                     "fgd": m[name]["fgd"], "bc": m[name]["bc"], "wrist_loudness_r": m[name]["wrist_loudness_r"]})
        print(json.dumps(rows[-1]), flush=True)
    return rows


HOPS = (0.1, 0.2, 0.5, 1.0, None)  # seconds; None = the window hop (64 frames, 4 carried over)


def _hop_name(hop) -> str:
    return "window (2 s)" if hop is None else f"{hop:g} s"


def hop_table(runs: dict, cache: str, evaluator: str, hops, audio: np.ndarray, samples: int = 1, quality: bool = True,
              right_context: float = 0.0, sampler=None) -> list[dict]:
    """For each stage-2 run (``{label: workdir}``) and hop, with ``sampler`` (default MAR's) at ``right_context``
    (seconds): the latency of ``audio`` paced at
    speaking speed (p50 / p95 / max, kept up), the compute per second of speech (the test split streamed unpaced,
    warm), quality (``magjax evaluate --controls`` of the streamed motion: FGD, BC and its gap over the
    phrase-shuffled control, wrist-loudness r) and seams (the fastest joint's speed across the steps where a new
    window's frames begin, against the ground truth's 99th percentile of frame-to-frame speed)."""
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.data.cache import FeatureCache
    from magjax.eval.evaluate import SHUFFLED_ROW, evaluate
    from magjax.eval.hints import speeds
    from magjax.generation.generator import Generator, Request
    from magjax.generation.sampling import SamplerConfig
    from magjax.generation.stream import GestureStream, generate_live, run_stream
    from magjax.readers.beat2 import Beat2Corpus

    sampler = sampler or SamplerConfig()
    fc = FeatureCache(cache)
    corpus = Beat2Corpus(fc.manifest["selection"]["root"])
    test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"]]
    body = default_body_model()
    p99 = float(np.percentile(np.concatenate([speeds(joint_positions(body, s.motion.poses, s.motion.betas)) for s in test]), 99))
    rows = []
    for label, run in runs.items():
        gen = Generator.load(run)
        for hop in hops:
            live = live_config(right_context, hop)
            st = GestureStream(gen, speaker=0, sampler=sampler, live=live)
            st.warm_up()
            frames, rep = run_stream(st, (audio[i: i + 320] for i in range(0, len(audio), 320)), realtime=True)
            row = {"model": label, "hop": _hop_name(hop), "sampler": sampler.describe(), "right_context_s": right_context,
                   "hop_frames": st.hop,
                   "decoder_lookahead": gen.model.codec.lookahead,
                   "p50_s": round(rep.latency_p50, 3), "p95_s": round(rep.latency_p95, 3), "max_s": round(rep.latency_max, 3),
                   "algorithmic_max_s": round(rep.algorithmic_max, 3), "kept_up": rep.kept_up, "max_lag_s": round(rep.max_lag_s, 3)}
            if quality:
                reqs = [Request([s.audio], len(s.audio), s.speaker.index, s.words, 0) for s in test]
                generate_live(gen, reqs[:1], sampler=sampler, live=live)  # compiled before the clock
                t0 = time.perf_counter()
                motions = generate_live(gen, reqs, sampler=sampler, live=live)
                row["compute_per_speech_s"] = round((time.perf_counter() - t0) / sum(len(s.audio) / 16000 for s in test), 3)
                seam = []
                for s, m in zip(test, motions, strict=True):
                    v = speeds(joint_positions(body, m.poses, s.motion.betas))
                    first = st.hop if hop is not None else st.length  # the first frame of window 1, then every hop
                    for e in range(first, len(v), st.hop):
                        seam.append(float(v[e - 1: e + 1].max()))
                row.update(seam_speed_max=round(max(seam), 3), seams_over_gt_p99=round(float(np.mean(np.asarray(seam) > p99)), 3),
                           gt_speed_p99=round(p99, 3))
                report = evaluate(run, cache, evaluator=evaluator, samples=samples, controls=True, sampler=sampler,
                                  generate=functools.partial(generate_live, live=live))
                r = {x["name"]: x for x in report["rows"]}
                m, sh = r["MAG (this checkpoint)"], r[SHUFFLED_ROW["phrases"]]
                row.update(fgd=m["fgd"], bc=m["bc"], bc_gap=m["bc"] - sh["bc"], wrist_loudness_r=m["wrist_loudness_r"])
            print(json.dumps(row), flush=True)
            rows.append(row)
    return rows


def reconstruction(runs: dict, cache: str) -> list[dict]:
    """Each stage-1 run's reconstruction of the test split (``reconstruction_report``: mean joint angle error)."""
    from magjax.data.cache import FeatureCache
    from magjax.train.runs import load_run
    from magjax.trained.reconstruction import reconstruction_report

    fc, rows = FeatureCache(cache), []
    for label, path in runs.items():
        run = load_run(path, "mtavae", needs="a stage-1 workdir")
        rows.append({"stage1": label, "causal_decoder": run.task.cfg.vae.causal_decoder,
                     "test_angle_deg": round(float(reconstruction_report(run.task.cfg, run.params, fc)["angle_deg"]), 4)})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _labelled(items) -> dict:
    out = {}
    for item in items or ():
        label, _, path = item.rpartition("=")
        out[label or path] = path
    return out


def main(argv=None) -> int:
    p = topic_parser("stream", __doc__)
    add_run_args(p)
    p.add_argument("--right-context", type=float, default=LIVE.right_context, help="the latency table's right context (s)")
    p.add_argument("--paper-preset", default="live", help="sampler preset of the paper-size latency row (default live; fast: "
                   "the model with a flow-matching head)")
    p.add_argument("--paper-hops", nargs="+", default=["window"], help="hops of the paper-size latency rows, in seconds or 'window' "
                   "(the window hop, 2 s; default)")
    p.add_argument("--paper-causal", action="store_true", help="the paper-size rows over a causal stage 1 (no decoder look-ahead)")
    p.add_argument("--hubert-context", default=str(LIVE.hubert_context), help="the paper-size rows' live HuBERT context in "
                   f"seconds, or 'chunk' (each chunk's own forward; default {LIVE.hubert_context:g})")
    p.add_argument("--skip-latency", action="store_true")
    p.add_argument("--skip-quality", action="store_true")
    p.add_argument("--json", help="write the rows here too")
    p.add_argument("--quick", action="store_true", help="CI smoke run: tiny only, 4 s, one right context, no offline rows, "
                   "--preset live's sampler")
    p.add_argument("--hops", nargs="+", metavar="LABEL=WORKDIR", help="the hop table instead: these stage-2 runs (e.g. "
                   "'causal, spans=runs/mmag_spans'), each at every hop of --hop-list")
    p.add_argument("--hop-list", nargs="+", default=None, help="hops in seconds, or 'window' (default 0.1 0.2 0.5 1 window)")
    p.add_argument("--stage1", nargs="+", metavar="LABEL=WORKDIR", help="with --hops: these stage-1 runs' reconstruction too")
    p.add_argument("--hop-seconds", type=float, default=30.0, help="seconds of paced speech per hop-table latency run (default 30)")
    p.add_argument("--hop-right-context", type=float, default=0.0, help="the hop table's right context (s, default 0)")
    p.add_argument("--hop-samples", type=int, default=2, help="samples per test sequence in the hop table's quality (default 2)")
    p.add_argument("--hop-preset", default="mar", help="the hop table's sampler preset (default mar; fast for flow heads)")
    args = p.parse_args(argv)
    from magjax.generation.sampling import PRESETS

    run, cache, evaluator = resolve_run(p, args, "give --demo DIR, or --run, --cache and --evaluator")
    out: dict = {}
    if args.hops:
        from scripts.bench.fixtures import speech_wav

        hops = HOPS if args.hop_list is None else tuple(None if h == "window" else float(h) for h in args.hop_list)
        with tempfile.TemporaryDirectory() as tmp:
            audio = speech_wav(tmp, args.hop_seconds)
        if args.stage1:
            out["reconstruction"] = reconstruction(_labelled(args.stage1), cache)
        out["hops"] = hop_table(_labelled(args.hops), cache, evaluator, hops, audio, samples=args.hop_samples,
                                quality=not args.skip_quality, right_context=args.hop_right_context,
                                sampler=PRESETS[args.hop_preset])
        write_json(args.json, out)
        return 0
    if not args.skip_latency:
        from magjax.generation.generator import Generator
        from scripts.bench.fixtures import bench_generator, speech_wav

        seconds = 4 if args.quick else 60
        with tempfile.TemporaryDirectory() as tmp:
            audio = speech_wav(tmp, seconds)
            out["latency"] = [latency(Generator.load(run), "tiny (the demo's run)", audio, args.right_context,
                                      "live" if args.quick else "mar")]
            if not args.quick:
                from magjax.generation.sampling import STEP_METHODS

                method = PRESETS[args.paper_preset].method  # a preset for a flow head (fast) times a flow head
                _, _, gen, label = bench_generator("paper", tmp, process=STEP_METHODS[method].processes[0] if method else "ddpm",
                                                   causal=args.paper_causal)
                label += ", causal stage 1" if args.paper_causal else ""
                for hop in args.paper_hops:
                    out["latency"].append(latency(gen, label, audio, args.right_context, args.paper_preset,
                                                  None if hop == "window" else float(hop),
                                                  None if args.hubert_context == "chunk" else float(args.hubert_context)))
    if not args.skip_quality:
        out["right_context"] = right_context_table(run, cache, evaluator, (0.25,) if args.quick else CONTEXTS, baseline=not args.quick,
                                                   sampler=PRESETS["live"] if args.quick else None)
    if args.quick and not args.skip_latency:  # one hop-table row, latency only
        out["hops"] = hop_table({"tiny": run}, cache, evaluator, (0.5,), audio, quality=False, sampler=PRESETS["live"])
    write_json(args.json, out)
    return 0
