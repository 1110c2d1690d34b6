"""``magjax evaluate`` on a test split built like BEAT2's: wall time split into generation and scoring,
and how many programs XLA compiled, per function.

    python -m scripts.bench evaluate --out runs/bench_eval            # builds the corpus and tiny models once
    python -m scripts.bench evaluate --out runs/bench_eval --evaluate-only --json eval.json
    python -m scripts.bench evaluate --out runs/bench_eval --evaluate-only --bc-readings   # BC by audio rule

The corpus is synthetic (``SyntheticConfig.test_clip_seconds``): one speaker whose test split is 15
recordings of 40-90 s, every length different, each wav 0.5 s longer than its motion (as in BEAT2);
train and val are 3 minutes of 30-s clips. The models are the demo's tiny ones (``magjax demo --quick``'s
steps); their values do not change the shapes compiled or the time per window. ``--evaluate-only``
imports nothing newer than ``magjax.eval.evaluate.evaluate`` and ``Generator.generate``, so the same
script measures another checkout of magjax (``PYTHONPATH=OTHER_CHECKOUT``) on the same folder.

Compiles are counted from JAX's own log (``jax_log_compiles``): one line per program compiled, named by
the jitted function (or the primitive, for operations run eagerly one by one).
"""

from __future__ import annotations

import collections
import inspect
import json
import logging
import os
import re
import time

from scripts.bench.timing import topic_parser, write_json

TEST_SECONDS = (40.3, 43.7, 47.1, 50.6, 53.9, 57.2, 60.8, 64.1, 67.4, 70.9, 74.2, 77.6, 81.3, 84.5, 89.8)


def build(out: str) -> None:
    """The corpus, its cache, and the tiny evaluator, stage-1 and stage-2 runs (skipped when present)."""
    from magjax.commands.demo import NO_EVAL, QUICK_PREPARE, QUICK_STEPS
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig, SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus
    from magjax.train.runs import train_stage

    root, cache = os.path.join(out, "corpus"), os.path.join(out, "cache")
    if not os.path.exists(os.path.join(root, "README.txt")):
        make_synthetic_corpus(root, SyntheticConfig(speakers=1, minutes=3.0, clip_seconds=30.0, test_clip_seconds=TEST_SECONDS,
                                                    audio_tail_seconds=0.5))
    if not os.path.exists(os.path.join(cache, "manifest.json")):
        prepare(Beat2DataConfig(root=root), QUICK_PREPARE, cache, progress=False)
    common = dict(overrides=NO_EVAL, devices=1, progress=False)
    train_stage("evaluator", f"configs/fgd_evaluator.py:tiny,steps={QUICK_STEPS['evaluator']}", cache, os.path.join(out, "fgd"), **common)
    train_stage("vae", f"configs/mtavae_beat2.py:vae,tiny,steps={QUICK_STEPS['vae']}", cache, os.path.join(out, "vae"), **common)
    train_stage("mmag", f"configs/mag_beat2.py:mag,tiny,steps={QUICK_STEPS['mmag']}", cache, os.path.join(out, "mmag"),
                vae=os.path.join(out, "vae"), **common)


class CompileCounter(logging.Handler):
    """Counts JAX's "Compiling <name> ..." log lines by name."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.counts: collections.Counter = collections.Counter()

    def emit(self, record):
        m = re.match(r"Compiling (\S+)", record.getMessage())
        if m:
            self.counts[m.group(1)] += 1


def measure(out: str, protocol: str | None, kind: str) -> dict:
    """One ``evaluate`` of the stage-2 (``kind="mmag"``) or stage-1 (``"vae"``) run, timed and counted."""
    import jax

    jax.config.update("jax_log_compiles", True)
    counter = CompileCounter()
    logging.getLogger("jax").addHandler(counter)  # JAX's loggers below it propagate here (one count per compile)
    from magjax.commands.demo import QUICK_SAMPLER
    from magjax.eval import evaluate as ev
    from magjax.generation.generator import Generator

    spent = {"generation_s": 0.0}
    original = Generator.generate

    def timed(self, *a, **k):
        t = time.perf_counter()
        try:
            return original(self, *a, **k)
        finally:
            spent["generation_s"] += time.perf_counter() - t

    Generator.generate = timed
    kwargs = {"evaluator": os.path.join(out, "fgd"), "sampler": QUICK_SAMPLER}
    if protocol and "protocol" in inspect.signature(ev.evaluate).parameters:
        kwargs["protocol"] = protocol
    t0 = time.perf_counter()
    report = ev.evaluate(os.path.join(out, kind), os.path.join(out, "cache"), **kwargs)
    total = time.perf_counter() - t0
    Generator.generate = original
    if "timing" in report:  # evaluate's own split (its batched generation does not go through generate)
        spent["generation_s"] = report["timing"]["generation_s"]
    top = counter.counts.most_common()
    return {"kind": kind, "protocol": report.get("protocol", "full (the only one)"), "sequences": len(report["sequences"]),
            "frames_in_files": report.get("frames_in_files", report["frames"]), "frames_scored": report["frames"],
            "total_s": round(total, 1), "generation_s": round(spent["generation_s"], 1),
            "scoring_s": round(total - spent["generation_s"], 1), "compiles": sum(counter.counts.values()),
            "compiles_by_function": dict(top), "bc": report["rows"][0]["bc"], "bc_ground_truth": report["rows"][-1]["bc"],
            "fgd": report["rows"][0]["fgd"]}


def bc_readings(out: str) -> dict:
    """Dataset BC of the ground-truth test motion under each BC audio rule and reading: how much the
    choices move the number (EMAGE's tables print BC x10)."""
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.eval.metrics import beat_consistency, dataset_beat_consistency, load_audio_like_emage, mean_joint_speed
    from magjax.readers.beat2 import Beat2Corpus

    corpus = Beat2Corpus(os.path.join(out, "corpus"))
    body = default_body_model()
    mean_vel = mean_joint_speed(corpus, "train", body)
    test = list(corpus.sequences("test"))
    joints = [joint_positions(body, s.motion.poses, s.motion.betas) for s in test]
    emage_audio = [load_audio_like_emage(corpus.path("audio", s.id)) for s in test]
    rules = {
        "onsets to the motion's end (no file rule), stored wav": lambda j, s, a: beat_consistency(
            j, s.audio, mean_velocity=mean_vel, file_samples=len(s.audio) + 10**9),
        "EMAGE original: file end - 2 s, stored wav": lambda j, s, a: beat_consistency(j, s.audio, mean_velocity=mean_vel),
        "EMAGE original: file end - 2 s, wav through 22.05 kHz (default)": lambda j, s, a: beat_consistency(j, a, mean_velocity=mean_vel),
    }
    frames = [s.num_frames for s in test]
    out_rows = {}
    for name, rule in rules.items():
        per = [rule(j, s, a) for j, s, a in zip(joints, test, emage_audio, strict=True)]
        out_rows[name] = {"bc_x10": round(10 * dataset_beat_consistency(per, frames), 4), "per_sequence": per}
    return out_rows


def main(argv=None) -> int:
    p = topic_parser("evaluate", __doc__)
    p.add_argument("--out", required=True, help="folder for the corpus, cache and runs (reused)")
    p.add_argument("--evaluate-only", action="store_true", help="only measure (the folder must be built)")
    p.add_argument("--kind", choices=("mmag", "vae"), default="mmag", help="evaluate the stage-2 or the stage-1 run")
    p.add_argument("--protocol", choices=("emage", "full"), help="stage-2 protocol (default: evaluate's default)")
    p.add_argument("--json", help="write the result here too")
    p.add_argument("--bc-readings", action="store_true", help="only the ground truth's BC under each audio rule and reading")
    args = p.parse_args(argv)
    if not args.evaluate_only:
        build(args.out)
    if args.bc_readings:
        res = bc_readings(args.out)
        for name, row in res.items():
            print(f"  BC x10 {row['bc_x10']:.4f}  {name}")
        write_json(args.json, res)
        return 0
    res = measure(args.out, args.protocol, args.kind)
    res["python_path"] = os.environ.get("PYTHONPATH", "")
    print(json.dumps({k: v for k, v in res.items() if k != "compiles_by_function"}, indent=1))
    print("compiles by function (most first):")
    for name, n in list(res["compiles_by_function"].items())[:25]:
        print(f"  {n:4d}  {name}")
    write_json(args.json, res)
    return 0
