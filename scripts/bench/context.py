"""How much audio context does the motion need? A deterministic probe beside stage 2.

    python -m scripts.bench context --run runs/mmag --data data/synthetic [--windows 4 12 20] [--json out.json]

For each half-width W, an MLP (scikit-learn, 256 x 256) learns the stage-1 tokens of a frame from the
standardised onset/amplitude and first four MFCC of the frames within +-W of it, on the training split of
the run's feature cache; its predictions for each test and val sequence of ``--data`` are decoded by the
run's stage-1 decoders and scored like generated motion: correlation with the true tokens, BC against
the true audio for motion predicted from the true audio and from the audio shuffled in 1-s blocks, and the
wrist speed around the audio onsets (1 = the training mean). The probe is the conditional mean a model
with a W-frame view of the audio can reach; if it separates true from shuffled audio at some W and stage 2
does not, stage 2 is not using what the features hold (docs/stage2_conditioning.md, section 9).
"""

from __future__ import annotations

import numpy as np

from scripts.bench.timing import topic_parser, write_json


def _windows(low: np.ndarray, w: int) -> np.ndarray:
    """[T, F] -> [T, (2w + 1) F]: each frame with its +-w neighbours (edges repeated)."""
    padded = np.pad(low, ((w, w), (0, 0)), mode="edge")
    return np.stack([padded[t : t + 2 * w + 1].ravel() for t in range(len(low))])


def main(argv=None) -> int:
    from sklearn.neural_network import MLPRegressor

    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.eval.metrics import audio_beats, beat_consistency, joint_speed, mean_joint_speed
    from magjax.eval.shuffle import shuffle_seconds
    from magjax.generation.generator import Generator, parts_to_poses
    from magjax.readers.beat2 import Beat2Corpus, Motion
    from magjax.train.runs import load_run

    p = topic_parser("context", __doc__)
    p.add_argument("--run", required=True, help="stage-2 workdir (its stage-1 run and feature cache are used)")
    p.add_argument("--data", required=True, help="BEAT2-format root with the test and val splits")
    p.add_argument("--windows", type=int, nargs="+", default=[4, 12, 20], help="half-widths W of the audio view, frames")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)

    run = load_run(args.run, "mmag", needs="the probe needs a stage-2 (magjax train mmag) workdir")
    gen, task, cache = Generator.from_model(run.gesture_model()), run.task, run.cache  # the cache the run was trained on
    columns = list(range(4)) + [task.cfg.fusion.low_dim - 2, task.cfg.fusion.low_dim - 1]  # MFCC 0-3, onset, amplitude

    def low(feats):
        return np.asarray(task.audio_text({k: np.asarray(v)[None] for k, v in feats.items()})[0][0])[:, columns]

    def training_set(w):
        xs, ys = [], []
        for s in cache.sequences("train"):
            o, n = s["offset"], s["frames"]
            feats = {k: cache.array("train", k)[o : o + n] for k in ("mfcc", "onset_amp")}
            xs.append(_windows(low(feats), w))
            ys.append(np.asarray(gen.encode({q: np.asarray(cache.array("train", q)[o : o + n])[None] for q in task.vae.cfg.parts}))[0])
        return np.concatenate(xs), np.concatenate(ys)

    corpus = Beat2Corpus(args.data)
    body = default_body_model()
    fk = lambda m: joint_positions(body, m.poses, m.betas, m.trans)
    mean_v = mean_joint_speed(corpus, "train", body)
    held_out = list(corpus.sequences("test")) + list(corpus.sequences("val"))

    def around_onsets(joints, onsets, half=15):
        speed = joint_speed(joints)[:, [20, 21]].mean(1) / mean_v[[20, 21]].mean()
        rows = [speed[int(round(t * 30)) + 60 - half : int(round(t * 30)) + 60 + half + 1] for t in onsets]
        return np.mean([r for r in rows if len(r) == 2 * half + 1], axis=0)

    def corr(x, g):
        x, g = x - x.mean(0), g - g.mean(0)
        return float(np.mean(np.sum(x * g, 0) / np.sqrt(np.sum(x * x, 0) * np.sum(g * g, 0) + 1e-12)))

    results = []
    for w in args.windows:
        x, y = training_set(w)
        mlp = MLPRegressor(hidden_layer_sizes=(256, 256), max_iter=args.epochs, random_state=0).fit(x, y)
        row = {"window": w, "token_corr": [], "bc": [], "bc_shuffled": [], "wrist_speed": []}
        for s in held_out:
            n = s.motion.num_frames
            onsets = audio_beats(s.audio, n_frames=n)
            truth = np.asarray(gen.encode(gen.motion_parts(s.motion)))[0]
            for key, audio in (("bc", s.audio), ("bc_shuffled", shuffle_seconds(s.audio))):
                pred = mlp.predict(_windows(low(gen.features(audio, n)), w)).astype(np.float32)
                poses, trans, _ = parts_to_poses(gen.decode(pred), gen.model.codec.specs)
                motion = Motion(poses, trans, s.motion.betas, s.motion.expressions, 30)
                joints = fk(motion)
                row[key].append(beat_consistency(joints, s.audio, mean_velocity=mean_v))
                if key == "bc":
                    row["token_corr"].append(corr(pred, truth[: len(pred)]))
                    row["wrist_speed"].append(around_onsets(joints, onsets))
        row = {"window": w, "token_corr": float(np.mean(row["token_corr"])), "bc": float(np.mean(row["bc"])),
               "bc_shuffled": float(np.mean(row["bc_shuffled"])),
               "wrist_speed_m15_to_15_step3": np.mean(row["wrist_speed"], 0)[::3].round(2).tolist()}
        results.append(row)
        print(f"W {w:3d}: token corr {row['token_corr']:.3f}  BC {row['bc']:.3f}  BC from shuffled audio {row['bc_shuffled']:.3f}  "
              f"wrist speed at onset -15..15 (step 3): {' '.join(f'{v:.2f}' for v in row['wrist_speed_m15_to_15_step3'])}", flush=True)
    write_json(args.json, {"run": args.run, "data": args.data, "rows": results})
    return 0
