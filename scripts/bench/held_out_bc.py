"""Does a trained stage 2 follow the beats of speech it never trained on? The held-out BC gap.

    python -m scripts.bench held_out_bc --run demo_out/runs/mmag --data demo_out/data --minutes 9 --out held_out [--json out.json]

The synthetic corpus is built clip by clip from its seed, so ``make-data synthetic`` with the config of
``--data`` and more ``--minutes`` per speaker repeats its clips and adds clips of the same speakers and
styles. Every sequence of that larger corpus that is not in the training split of ``--data`` is generated
twice, one sample each (``--seed``): from its true audio and words, and from the same audio and words
shuffled by phrase. The gap of a sequence is BC(own) - BC(control), both against the true audio; the script
prints the mean gap +- one standard error and how many sequences are above 0 (BENCHMARKS.md, "Does stage 2
listen?"). On the demo's run (``--minutes 9``): 56 sequences of 30 s.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from scripts.bench.timing import topic_parser, write_json


def held_out_gaps(run: str, data: str, out: str, minutes: float, seed: int = 0) -> np.ndarray:
    """BC gap of each held-out sequence [N] (see the module docstring)."""
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.core.errors import DataError
    from magjax.eval.metrics import beat_consistency, mean_joint_speed
    from magjax.eval.shuffle import shuffle
    from magjax.generation.generator import Generator
    from magjax.readers.beat2 import Beat2Corpus
    from magjax.readers.synthetic import make_synthetic_corpus, read_synthetic_config

    cfg = read_synthetic_config(data)
    if minutes <= cfg.minutes:
        raise DataError(f"--minutes {minutes} adds no clips to {data} ({cfg.minutes} minutes per speaker): raise it")
    trained_on = Beat2Corpus(data)
    make_synthetic_corpus(out, dataclasses.replace(cfg, minutes=minutes))
    held = Beat2Corpus(out)
    first = trained_on.ids("test")[0]  # the premise: the larger corpus repeats the clips of --data
    if not np.array_equal(held.load(first).audio, trained_on.load(first).audio):
        raise DataError(f"{out} does not repeat the clips of {data}: was {data} written by another corpus version?")
    body = default_body_model()
    mean_vel = mean_joint_speed(trained_on, "train", body)
    trained = set(trained_on.ids("train"))
    gen = Generator.load(run)
    gaps = []
    for i in [i for i in held.ids() if i not in trained]:
        s = held.load(i)
        own = gen.generate(s.audio, speaker=s.speaker.index, words=s.words, seed=seed)
        audio, words, _ = shuffle(s.audio, s.words, how="phrases", seed=seed)
        control = gen.generate(audio, speaker=s.speaker.index, words=words, seed=seed)
        bc = [beat_consistency(joint_positions(body, m.poses, s.motion.betas), s.audio, mean_velocity=mean_vel)
              for m in (own, control)]
        gaps.append(bc[0] - bc[1])
    return np.asarray(gaps)


def main(argv=None) -> int:
    from magjax.core.errors import MagjaxError

    p = topic_parser("held_out_bc", __doc__)
    p.add_argument("--run", required=True, help="stage-2 workdir (magjax train mmag)")
    p.add_argument("--data", required=True, help="the synthetic corpus the run was trained on (magjax make-data synthetic)")
    p.add_argument("--minutes", type=float, default=9.0, help="minutes per speaker of the larger corpus")
    p.add_argument("--out", required=True, help="where to write the larger corpus")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the gaps here")
    args = p.parse_args(argv)
    try:
        gaps = held_out_gaps(args.run, args.data, args.out, args.minutes, args.seed)
    except MagjaxError as e:
        print(f"held_out_bc: error: {e}", file=sys.stderr)
        return 2
    se = float(gaps.std(ddof=1) / np.sqrt(len(gaps))) if len(gaps) > 1 else float("nan")
    print(f"{len(gaps)} held-out sequences: BC gap {gaps.mean():+.4f} +- {se:.4f}, {int((gaps > 0).sum())}/{len(gaps)} > 0")
    write_json(args.json, {"gaps": gaps.tolist(), "mean": float(gaps.mean()), "se": se})
    return 0
