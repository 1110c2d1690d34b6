"""Does stage 2 listen? Beat consistency of motion generated from the true test audio vs from the same
audio shuffled in 1-second blocks, both scored against the true audio (plus ground truth for reference).

    python scripts/conditioning_check.py --run runs/mmag --data data/synthetic [--samples 2]

Joint positions come from the built-in skeleton; the BC normaliser (mean joint speed) from the root's
training split, as EMAGE's ``mean_vel_smplxflame_30.npy`` is computed from its data.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main(argv=None) -> int:
    from magjax.body import default_body_model, forward_kinematics
    from magjax.data.beat2 import Beat2Corpus
    from magjax.eval.metrics import beat_consistency, dataset_beat_consistency, joint_speed
    from magjax.generate import Generator

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="stage-2 workdir")
    p.add_argument("--data", required=True, help="BEAT2-format root with the test split")
    p.add_argument("--samples", type=int, default=2, help="samples per sequence and condition")
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)

    body = default_body_model()
    corpus = Beat2Corpus(args.data)
    fk = lambda m: np.asarray(forward_kinematics(body, m.poses, m.betas, trans=m.trans))
    mean_vel = np.mean(np.concatenate([joint_speed(fk(s.motion)) for s in corpus.sequences("train", audio=False, text=False)]), axis=0)
    gen = Generator.load(args.run)
    rows = {"true": [], "shuffled": [], "ground_truth": []}
    lengths = []
    for seq in corpus.sequences("test"):
        audio = seq.audio
        sec = 16000
        blocks = [audio[i : i + sec] for i in range(0, len(audio) - sec + 1, sec)]
        order = np.random.default_rng(0).permutation(len(blocks))
        shuffled = np.concatenate([blocks[i] for i in order] + [audio[len(blocks) * sec :]])
        for name, a in (("true", audio), ("shuffled", shuffled)):
            scores = []
            for k in range(args.samples):
                m = gen.generate(a, speaker=seq.speaker.index, words=None, seed=k)
                scores.append(beat_consistency(fk(m), audio, mean_velocity=mean_vel))
            rows[name].append(float(np.mean(scores)))
        rows["ground_truth"].append(beat_consistency(fk(seq.motion), audio, mean_velocity=mean_vel))
        lengths.append(seq.num_frames)
    out = {k: dataset_beat_consistency(v, lengths) for k, v in rows.items()}
    out["per_sequence"] = rows
    print(json.dumps({k: v for k, v in out.items() if k != "per_sequence"}, indent=1))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
