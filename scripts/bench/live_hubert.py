"""Live chunks' HuBERT features: what each way of computing them costs, and how far it moves the features and the
motion from offline generation's.

    python -m scripts.bench live_hubert --run RUN --cache CACHE            # all three tables, a stage-2 run with HuBERT
    python -m scripts.bench live_hubert --quick --run RUN --cache CACHE    # CI smoke run (short audio, one option)

Options (``OPTIONS``): each chunk's own forward over its audio and 2 s before it (``hubert_context=None``), and
``LiveHubert`` (the stream's front-end once per sample, on the offline frame phase, running normalisation
statistics) with 2, 1 and 0.5 s of frames before the chunk. Live chunks at a 0.5-s hop (``LIVE.hop``).

* ``features``: per option and right context (0 and ``LIVE.right_context``), the compute per chunk (median over a
  60-s synthetic recording's chunks, warm) with the run's HuBERT, and the features' mean relative L2 distance per
  frame from the offline features of the same recording (past its first 2 s).
* ``overlap``: the other option for a chunk's features, computing the next hop's while the current window samples:
  a window of the paper-size model with a flow head and a chunk's features run one after the other and in two
  threads (their wall time; ``bench_generator('paper')``, random weights).
* ``motion``: the run's held-out test split streamed at ``LIVE.right_context`` per option, at the window hop (where
  the windows are offline generation's and only the features differ) and at ``LIVE.hop``: the mean per-joint
  position error against offline generation at the same seed (mm, the built-in skeleton), beside offline
  generation at another seed.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import threading
import time

import numpy as np

from magjax.core.live import LIVE, LiveConfig
from scripts.bench.timing import topic_parser, write_json

OPTIONS = {"per chunk, 2 s": None, "live, 2 s": 2.0, "live, 1 s": 1.0, "live, 0.5 s": 0.5}


def _grid(gen, right: float):
    from magjax.generation.engine import FeatureGrid

    length = gen.model.length
    return FeatureGrid.live(length, int(round(LIVE.hop * 30)), gen.CONTEXT_FRAMES, int(round(right * 30)))


def chunk_rows(gen, audio: np.ndarray, options: dict, rights) -> list[dict]:
    """Per option and right context: compute per chunk, relative distance from the offline features."""
    n = int(len(audio) / 16000 * 30)
    offline = gen.features(audio, n)["hubert"]
    rows = []
    for right in rights:
        for name, context in options.items():
            chunker = gen.chunker(_grid(gen, right), hubert_context=context)
            times, extract = [], chunker.extract

            def timed(*a, extract=extract, times=times):
                t0 = time.perf_counter()
                out = extract(*a)
                times.append(time.perf_counter() - t0)
                return out

            chunker.extract = timed
            chunker.end(n, len(audio))
            chunker.push(audio)
            feats = np.concatenate([f["hubert"] for _, f in chunker.chunks()])
            d = np.linalg.norm(feats[60:] - offline[60:], axis=1) / np.linalg.norm(offline[60:], axis=1)
            rows.append({"option": name, "right_context_s": right, "chunk_s": round(statistics.median(times[2:]), 4),
                         "feature_distance": round(float(d.mean()), 4), "chunks": len(times)})
            print(rows[-1], flush=True)
    return rows


def overlap_row(tmp: str, audio: np.ndarray, context: float | None) -> dict:
    """A paper-size window and one chunk's features, one after the other and in two threads."""
    from magjax.core.conventions import SAMPLES_PER_FRAME
    from magjax.generation.sampling import PRESETS
    from magjax.generation.stream import GestureStream
    from scripts.bench.fixtures import bench_generator

    _, _, gen, label = bench_generator("paper", tmp, process="flow", causal=True)
    st = GestureStream(gen, speaker=0, sampler=PRESETS["fast"], live=LiveConfig(0.0, LIVE.hop, context))
    window = {k: v[None, : st.length] for k, v in gen.features(audio[: 16000 * 4], st.length).items()}
    row = gen.row(st.grid, speaker=0)
    grid, extract = st.grid, gen.chunker(st.grid, hubert_context=context).extract
    state = {"chunk": 0}

    def features():  # the next chunk's features (the recording's chunks in order, as a stream computes them)
        f0, f1 = grid.chunk(state["chunk"])
        state["chunk"] += 1
        a_frame, b_frame = max(0, f0 - grid.left), f1 + grid.right
        extract(audio[int(round(a_frame * SAMPLES_PER_FRAME)): int(round(b_frame * SAMPLES_PER_FRAME))], a_frame, b_frame, f0, f1)

    def window_step():
        st.engine.advance([row], [window])

    for _ in range(2):
        window_step()
        features()
    serial, parallel = [], []
    for _ in range(5):
        t0 = time.perf_counter()
        window_step()
        features()
        serial.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        th = threading.Thread(target=features)
        th.start()
        window_step()
        th.join()
        parallel.append(time.perf_counter() - t0)
    out = {"model": label, "hubert_context": context, "serial_s": round(statistics.median(serial), 4),
           "two_threads_s": round(statistics.median(parallel), 4)}
    print(out, flush=True)
    return out


def motion_rows(run: str, cache: str, options: dict, hops, limit: int | None = None, sampler=None) -> list[dict]:
    """The test split streamed per option and hop with ``sampler`` (default MAR's): joint error against offline
    generation at the same seed; the scale: offline generation at another seed against it."""
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.data.cache import FeatureCache
    from magjax.generation.generator import Generator
    from magjax.generation.sampling import SamplerConfig
    from magjax.generation.stream import GestureStream, run_stream
    from magjax.readers.beat2 import Beat2Corpus

    gen = Generator.load(run)
    fc = FeatureCache(cache)
    corpus = Beat2Corpus(fc.manifest["selection"]["root"])
    test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"][:limit]]
    body = default_body_model()
    joints = lambda s, m: joint_positions(body, m.poses, s.motion.betas)
    sampler = sampler or SamplerConfig()
    offline = [joints(s, gen.generate(s.audio, speaker=s.speaker.index, seed=0, sampler=sampler)) for s in test]
    other = [joints(s, gen.generate(s.audio, speaker=s.speaker.index, seed=1, sampler=sampler)) for s in test]
    mm = lambda pairs: round(1000 * float(np.mean([np.mean(np.linalg.norm(a - b, axis=-1)) for a, b in pairs])), 2)
    rows = [{"option": "offline generation at another seed", "hop_s": None, "joint_error_mm": mm(zip(other, offline, strict=True))}]
    print(rows[-1], flush=True)
    for hop in hops:
        for name, context in options.items():
            streamed = []
            for s in test:
                st = GestureStream(gen, speaker=s.speaker.index, seed=0, sampler=sampler, live=LiveConfig(LIVE.right_context, hop, context))
                frames, _ = run_stream(st, (s.audio[i: i + 320] for i in range(0, len(s.audio), 320)))
                streamed.append(joints(s, frames))
            rows.append({"option": name, "hop_s": hop, "joint_error_mm": mm(zip(streamed, offline, strict=True)), "sequences": len(test)})
            print(rows[-1], flush=True)
    return rows


def main(argv=None) -> int:
    p = topic_parser("live_hubert", __doc__)
    p.add_argument("--run", required=True, help="a stage-2 workdir whose features include HuBERT")
    p.add_argument("--cache", required=True, help="the run's feature cache (its test split is streamed)")
    p.add_argument("--skip-overlap", action="store_true", help="no paper-size overlap row")
    p.add_argument("--skip-features", action="store_true", help="no features table (nor overlap rows)")
    p.add_argument("--skip-motion", action="store_true")
    p.add_argument("--quick", action="store_true", help="CI smoke run: 6 s of audio, two options, one sequence, no overlap row, "
                   "--preset live's sampler")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    from magjax.generation.generator import Generator
    from magjax.generation.sampling import PRESETS
    from scripts.bench.fixtures import speech_wav
    from scripts.bench.timing import meta

    gen = Generator.load(args.run)
    if gen.hubert is None:
        p.error(f"{args.run}: the run has no HuBERT branch (train it with --config.use_hubert=True on a cache with hubert)")
    options = dict(list(OPTIONS.items())[:2]) if args.quick else OPTIONS
    out: dict = {"meta": meta(command=" ".join(sys.argv))}
    with tempfile.TemporaryDirectory() as tmp:
        audio = speech_wav(tmp, 6 if args.quick else 60)
        if not args.skip_features:
            out["features"] = chunk_rows(gen, audio, options, (0.0,) if args.quick else (0.0, LIVE.right_context))
        if not (args.quick or args.skip_overlap or args.skip_features):
            out["overlap"] = [overlap_row(tmp, audio, c) for c in (None, LIVE.hubert_context)]
    if not args.skip_motion:
        hops = (None,) if args.quick else (None, LIVE.hop)
        out["motion"] = motion_rows(args.run, args.cache, options, hops, 1 if args.quick else None,
                                    PRESETS["live"] if args.quick else None)
    write_json(args.json, out)
    return 0
