"""Gesture hints: fidelity to the kept motion, seams, whether the free parts still listen, in-filling, and cost.

    python scripts/bench_hints.py --demo demo_out                        # the demo's tiny run, its held-out split
    python scripts/bench_hints.py --run RUN --cache CACHE --evaluator FGD --json hints.json

On the held-out test sequences of a stage-2 run's cache (the demo's: synthetic speech, not BEAT2), each
sequence's own ground-truth motion is the hint, kept three ways (``magjax.generation.hints``):

- **keep a part**: the hands on every frame (a part hint: written back along each diffusion chain);
- **key poses**: every part on one frame every 2 s (temporal hints: tokens the transformer sees as revealed);
- **regenerate 2 s**: everything kept except the 2 s in the middle of the take (in-filling).

Per kind, next to unconstrained generation at the same seed: fidelity (the kept joints' rotation error
against the hint, degrees, next to the stage-1 VAE's own reconstruction of the hint: the floor); seams (the
fastest joint's speed on the frames either side of every hint edge, against the ground truth's 99th
percentile of frame-to-frame speed); listening (``magjax evaluate --controls`` with the hint: BC over the
phrase-shuffled control, which keeps the hint under other speech, and the wrist-loudness correlation);
for in-filling, the joint position error in the 2 s against the ground truth next to linear interpolation
of the edge poses and unconstrained generation; and the warm wall time of ``Generator.generate`` with the
hint against without.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from run_args import add_run_args, resolve_run  # noqa: E402

HOP = 60  # frames: a key pose every 2 s; the in-filled stretch is 2 s


def kinds(n: int) -> dict:
    """name -> make_hint keyword arguments for a sequence of ``n`` frames."""
    mid = n // 2 - HOP // 2
    return {"keep the hands": dict(parts=("hands",)),
            "key poses every 2 s": dict(frames=[(k, k + 1) for k in range(0, n, HOP)]),
            "regenerate 2 s": dict(frames=[(mid, mid + HOP)], keep=False)}


def _trimmed(motion, n: int):
    return type(motion)(motion.poses[:n], motion.trans[:n], motion.betas, motion.expressions[:n], motion.fps)


def kept_joints(hint, n_joints: int = 55) -> np.ndarray:
    """[T, 55] bool: the joints whose rotation the hint keeps (a joint's part's channels given)."""
    from magjax.body.parts import PART_JOINTS
    from magjax.core.conventions import PART_NAMES

    code = hint.given.shape[1] // len(PART_NAMES)
    out = np.zeros((len(hint), n_joints), bool)
    for i, p in enumerate(PART_NAMES):
        out[:, list(PART_JOINTS[p])] |= hint.given[:, i * code: (i + 1) * code].all(-1)[:, None]
    return out


def rotation_error_deg(poses_a, poses_b, mask) -> float:
    """Mean geodesic angle between the local joint rotations of two [T, 165] axis-angle sequences, over ``mask`` [T, 55]."""
    from magjax.body.geometry import axis_angle_to_matrix, geodesic_distance

    ra = axis_angle_to_matrix(np.asarray(poses_a, np.float32).reshape(-1, 55, 3))
    rb = axis_angle_to_matrix(np.asarray(poses_b, np.float32).reshape(-1, 55, 3))
    return float(np.degrees(np.asarray(geodesic_distance(ra, rb))[mask].mean()))


def edges(hint) -> list[int]:
    """Frames f where the temporal hint switches between kept and free between f - 1 and f."""
    whole = hint.given.all(-1)
    return [int(f) for f in np.flatnonzero(whole[1:] != whole[:-1]) + 1]


def speeds(joints) -> np.ndarray:
    """[T - 1]: the fastest joint's frame-to-frame speed (m/s)."""
    return np.linalg.norm(np.diff(joints, axis=0), axis=-1).max(-1) * 30.0


def run(run_dir: str, cache: str, evaluator: str, samples: int = 1, only=None, sampler=None) -> dict:
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.data.cache import FeatureCache
    from magjax.eval.evaluate import SHUFFLED_ROW, evaluate
    from magjax.generation.generator import Generator, parts_to_poses
    from magjax.generation.hints import make_hint
    from magjax.generation.sampling import SamplerConfig
    from magjax.readers.beat2 import Beat2Corpus

    gen = Generator.load(run_dir)
    scfg = sampler or SamplerConfig()
    fc = FeatureCache(cache)
    corpus = Beat2Corpus(fc.manifest["selection"]["root"])
    test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"]]
    body = default_body_model()
    out: dict = {"sequences": len(test), "frames": [s.motion.num_frames for s in test]}
    p99 = float(np.percentile(np.concatenate([speeds(joint_positions(body, s.motion.poses, s.motion.betas)) for s in test]), 99))
    out["gt_speed_p99_m_per_s"] = round(p99, 3)

    def report(hint_of):
        rep = evaluate(run_dir, cache, evaluator=evaluator, samples=samples, controls=True, hint=hint_of, sampler=sampler)
        rows = {r["name"]: r for r in rep["rows"]}
        m, sh = rows["MAG (this checkpoint)"], rows[SHUFFLED_ROW["phrases"]]
        return {"fgd": m["fgd"], "bc": m["bc"], "bc_gap": m["bc"] - sh["bc"], "wrist_loudness_r": m["wrist_loudness_r"],
                "shuffled_wrist_loudness_r": sh["wrist_loudness_r"]}

    out["unconstrained"] = {"listening": report(None)}
    print(json.dumps({"unconstrained": out["unconstrained"]}), flush=True)
    free = [gen.generate(s.audio, speaker=s.speaker.index, seed=0, sampler=scfg) for s in test]
    for name in only or kinds(100):
        hints = [make_hint(gen, _trimmed(s.motion, f.num_frames), f.num_frames, **kinds(f.num_frames)[name]) for s, f in zip(test, free)]
        fid, floor, seam, seam_free, infill, t_hint, t_free = [], [], [], [], {"generated": [], "linear": [], "unconstrained": []}, [], []
        for s, f, h in zip(test, free, hints):
            n = f.num_frames
            gen.generate(s.audio, speaker=s.speaker.index, seed=0, hint=h, sampler=scfg)  # compiles the hinted program once
            t0 = time.perf_counter()
            got = gen.generate(s.audio, speaker=s.speaker.index, seed=0, hint=h, sampler=scfg)
            t_hint.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            gen.generate(s.audio, speaker=s.speaker.index, seed=0, sampler=scfg)
            t_free.append(time.perf_counter() - t0)
            rec, _ = parts_to_poses(gen.decode_chunked(h.tokens))
            mask = kept_joints(h)
            fid.append(rotation_error_deg(got.poses, s.motion.poses[:n], mask))
            floor.append(rotation_error_deg(rec, s.motion.poses[:n], mask))
            j_got = joint_positions(body, got.poses, s.motion.betas)
            j_free = joint_positions(body, f.poses, s.motion.betas)
            v_got, v_free = speeds(j_got), speeds(j_free)
            for e in edges(h):  # the two frame steps around an edge: e - 1 -> e and e -> e + 1
                near = [i for i in (e - 1, e) if 0 <= i < len(v_got)]
                seam.append(float(v_got[near].max()))
                seam_free.append(float(v_free[near].max()))
            if name == "regenerate 2 s":
                (a, b), = [(e0, e1) for e0, e1 in zip(edges(h)[::2], edges(h)[1::2])]
                j_gt = joint_positions(body, s.motion.poses[:n], s.motion.betas)
                w = (np.arange(a, b) - (a - 1))[:, None, None] / (b - (a - 1))
                lerp = (1 - w) * j_gt[a - 1] + w * j_gt[b]
                for key, j in (("generated", j_got[a:b]), ("linear", lerp), ("unconstrained", j_free[a:b])):
                    infill[key].append(float(1000 * np.linalg.norm(j - j_gt[a:b], axis=-1).mean()))
        row = {"fidelity_deg": round(float(np.mean(fid)), 3), "vae_floor_deg": round(float(np.mean(floor)), 3),
               "seams": len(seam), "seam_speed_max": round(max(seam), 3) if seam else None,
               "seams_over_gt_p99": round(float(np.mean(np.asarray(seam) > p99)), 3) if seam else None,
               "unconstrained_speed_there_max": round(max(seam_free), 3) if seam else None,
               "seconds_hinted": round(float(np.sum(t_hint)), 3), "seconds_free": round(float(np.sum(t_free)), 3),
               "listening": report(lambda g, s, n, _k=name: make_hint(g, _trimmed(s.motion, n), n, **kinds(n)[_k]))}
        if name == "regenerate 2 s":
            row["infill_mm"] = {k: round(float(np.mean(v)), 2) for k, v in infill.items()}
        out[name] = row
        print(json.dumps({name: row}), flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_run_args(p)
    p.add_argument("--samples", type=int, default=1, help="samples per test sequence for the listening columns")
    p.add_argument("--json", help="write the results here too")
    p.add_argument("--kinds", nargs="+", metavar="KIND", help="these hint kinds only (default all: " + ", ".join(kinds(100)) + ")")
    p.add_argument("--quick", action="store_true", help="CI smoke run: the regeneration kind only, 4 rounds x 10 steps "
                   "(with --demo: the quick demo's run)")
    args = p.parse_args(argv)
    run_dir, cache, evaluator = resolve_run(p, args, "give --demo DIR, or --run, --cache and --evaluator")
    if args.quick:
        from magjax.commands.demo import QUICK_SAMPLER

        res = run(run_dir, cache, evaluator, args.samples, only=["regenerate 2 s"], sampler=QUICK_SAMPLER)
    else:
        unknown = set(args.kinds or ()) - set(kinds(100))
        if unknown:
            p.error(f"unknown hint kind {sorted(unknown)[0]!r}: use {', '.join(repr(k) for k in kinds(100))}")
        res = run(run_dir, cache, evaluator, args.samples, only=args.kinds)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
