"""Gesture hints judged on what they generate: in-filling, part hints, seams, the sampler alone, and cost.

    python -m scripts.bench hints --demo demo_out                                   # the demo's tiny run, held out
    python -m scripts.bench hints --run RUN --cache CACHE --json hints.json

On the held-out test sequences of a stage-2 run's cache (the demo's: synthetic speech, not BEAT2), each
sequence's own ground truth is the hint, at ``--seeds`` seeds; every figure is a mean over (sequence, seed)
pairs with its standard error (``magjax.eval.hints`` has the measures):

- **in-filling**: everything kept except spans of 0.5, 1, 2, 4 and 8 s (as many as fit, 2 s kept between), the
  hint made from the take with the spans zeroed (and checked: the output is the same from the take itself):
  the spans' joint position error against the ground truth, per part, with the joins ``offset``, ``blend``
  and ``cut`` (the sampler's motion as decoded), next to free generation (same seed, no hint), the boundary poses
  slerped (no model) and the stage-1 VAE's reconstruction (the floor); the ratio to free generation per
  (sequence, seed); the kept frames the window generating a span's frame holds either side (``window_context``);
- **part hints**: one part kept on every frame; the local rotation error of the other parts against the
  ground truth, next to free generation (``--compare`` adds other runs, e.g. a ``part_hints`` model);
- **seams**: at every hint edge, for each join, the fastest joint's speed and acceleration against the
  ground truth's 99th percentile, and the spans' speed distribution (p50, p95) against the ground truth's;
- **the sampler alone**: the 2-s in-filling with ``join="decode"`` (the decode of the sampled tokens
  everywhere): the kept joints' rotation error against the hint's own pose and against the VAE floor;
- **cost**: the warm wall time of ``Generator.generate`` with the 2-s in-filling hint against without.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from scripts.bench.fixtures import add_run_args, resolve_run
from scripts.bench.timing import topic_parser, write_json

SPANS_S = (0.5, 1.0, 2.0, 4.0, 8.0)
GAP_S = 2.0  # kept between two regenerated spans, and before the first and after the last


def _trimmed(m, n: int):
    return type(m)(m.poses[:n], m.trans[:n], m.betas, m.expressions[:n], m.fps)


def _stat(values) -> dict:
    from magjax.eval.hints import mean_se

    m, se = mean_se(values)
    return {"mean": round(m, 3), "se": round(se, 3), "n": len(values)}


class Bench:
    """The held-out sequences of a cache with their ground truth's joints and the VAE floor, for one or more
    stage-2 runs on the same stage 1."""

    def __init__(self, cache: str, sampler, seeds):
        from magjax.body import default_body_model
        from magjax.data.cache import FeatureCache
        from magjax.eval.hints import accelerations, speeds
        from magjax.readers.beat2 import Beat2Corpus

        fc = FeatureCache(cache)
        corpus = Beat2Corpus(fc.manifest["selection"]["root"])
        self.test = [corpus.load(i) for i in fc.manifest["selection"]["splits"]["test"]]
        self.body, self.sampler, self.seeds = default_body_model(), sampler, list(seeds)
        self.motions = [_trimmed(s.motion, int(len(s.audio) / 16000 * 30)) for s in self.test]
        self.gt = [self.joints(m.poses, s) for m, s in zip(self.motions, self.test, strict=True)]
        self.p99_speed = float(np.percentile(np.concatenate([speeds(j) for j in self.gt]), 99))
        self.p99_accel = float(np.percentile(np.concatenate([accelerations(j) for j in self.gt]), 99))

    def joints(self, poses, seq):
        from magjax.body.frames import joint_positions

        return joint_positions(self.body, poses, seq.motion.betas)

    def floor(self, gen) -> list:
        """Each sequence's ground truth through the run's stage-1 encoders and decoders: joints [T, J, 3]."""
        from magjax.generation.generator import parts_to_poses

        out = []
        for m, s in zip(self.motions, self.test, strict=True):
            poses, _, _ = parts_to_poses(gen.decode_chunked(gen.encode(gen.motion_parts(m))[0]), gen.model.codec.specs)
            out.append((poses, self.joints(poses, s)))
        return out

    def pairs(self):
        return [(i, seed) for i in range(len(self.test)) for seed in self.seeds]


def _seams(b: Bench, sv, sa) -> dict:
    sv, sa = np.asarray(sv), np.asarray(sa)
    return {"edges": len(sv), "speed_max": round(float(sv.max()), 3), "speed_over_gt_p99": int(np.sum(sv > b.p99_speed)),
            "accel_max": round(float(sa.max()), 2), "accel_over_gt_p99": int(np.sum(sa > b.p99_accel))}


def emptied(motion, where):
    """``motion`` with the frames of ``where`` (spans) set to zeros: what a regenerated span held, removed."""
    poses, trans, ex = motion.poses.copy(), motion.trans.copy(), motion.expressions.copy()
    for a, z in where:
        poses[a:z], trans[a:z], ex[a:z] = 0.0, 0.0, 0.0
    return type(motion)(poses, trans, motion.betas, ex, motion.fps)


def infilling(b: Bench, gen, free: dict, floor: list, spans_s, with_decode: bool = True) -> dict:
    """Per span length: the spans' joint error (the hint made from the take with the spans zeroed) per join
    (``blend`` leaves the span as ``cut`` does: only its seams differ), next to free generation, the boundary
    poses interpolated and the VAE floor; whether the output is the same from the take itself; context, seams
    and span speeds."""
    import dataclasses

    from magjax.eval.hints import edges, interpolated, position_error_mm, seam_dynamics, spans, speeds, window_context
    from magjax.generation.hints import make_hint

    out, joins = {}, ("offset", "blend", "cut")
    length_w, n_seed, kinds = gen.model.length, gen.model.seed_frames, (*joins, "free", "interpolated", "vae_floor")
    for length_s in spans_s:
        length, gap = int(round(length_s * 30)), int(round(GAP_S * 30))
        acc = {k: {p: [] for p in ("upper", "hands", "lower", "all")} for k in kinds}
        ratio = {j: [] for j in joins}
        seams = {j: ([], []) for j in joins}
        v = {k: [] for k in (*joins, "ground_truth", "free")}
        n_spans, ctx, independent = 0, [], None
        for i, seed in b.pairs():
            seq, motion, gt = b.test[i], b.motions[i], b.gt[i]
            n = motion.num_frames
            where = spans(n, length, gap)
            if not where:
                continue
            hint = make_hint(gen, emptied(motion, where), n, frames=where, keep=False)
            if seed == b.seeds[0]:
                ctx += [window_context(hint.given.all(-1), a, z, length_w, n_seed) for a, z in where]
            got = {}
            for join in joins:
                poses = gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, hint=dataclasses.replace(hint, join=join),
                                     sampler=b.sampler).poses
                got[join] = b.joints(poses, seq)
                if independent is None and join == "offset":  # the same from the take itself, its spans' content in
                    again = gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, sampler=b.sampler,
                                         hint=make_hint(gen, motion, n, frames=where, keep=False)).poses
                    independent = bool(np.array_equal(again, poses))
            fr = free[i, seed]
            per = {k: [] for k in acc}
            for a, z in where:
                lerp, _ = interpolated(motion.poses, motion.trans, a, z)
                for key, j in (*((k, got[k][a:z]) for k in joins), ("free", fr[a:z]), ("interpolated", b.joints(lerp, seq)),
                               ("vae_floor", floor[i][1][a:z])):
                    per[key].append(position_error_mm(j, gt[a:z]))
                for key, j in (*got.items(), ("ground_truth", gt), ("free", fr)):
                    v[key].append(speeds(j[max(0, a - 1): z + 1]))
            for key, rows in per.items():
                for p in acc[key]:
                    acc[key][p].append(float(np.mean([r[p] for r in rows])))
            for join in joins:
                ratio[join].append(acc[join]["all"][-1] / acc["free"]["all"][-1])
                sv, sa = seam_dynamics(got[join], edges(hint.given.all(-1)))
                seams[join][0].extend(sv)
                seams[join][1].extend(sa)
            n_spans += len(where)
        if not n_spans:
            continue
        row = {"spans": n_spans, "independent_of_span_content": independent,
               "error_mm": {k: {p: _stat(x) for p, x in parts.items()} for k, parts in acc.items()},
               "ratio_to_free": {j: _stat(ratio[j]) for j in joins},
               "window_context_frames": {"left": round(float(np.mean([c[0] for c in ctx])), 1),
                                         "right": round(float(np.mean([c[1] for c in ctx])), 1), "window": length_w},
               "seams": {j: _seams(b, sv, sa) for j, (sv, sa) in seams.items()},
               "span_speed": {k: {f"p{q}": round(float(np.percentile(np.concatenate(x), q)), 3) for q in (50, 95)} for k, x in v.items()}}
        out[f"{length_s:g} s"] = row
        print(json.dumps({"in-filling": {f"{length_s:g} s": {"ratio_to_free": row["ratio_to_free"], "spans": n_spans,
                                                             "independent_of_span_content": independent}}}), flush=True)
    if with_decode and 2.0 in spans_s:
        out["sampler alone (2 s, join decode)"] = sampler_alone(b, gen, floor)
    return out


def sampler_alone(b: Bench, gen, floor: list) -> dict:
    """The 2-s in-filling's kept frames with ``join="decode"``: the decode of the sampled tokens there, against
    the hint's own pose and against the VAE's reconstruction of it; and the seams so."""
    from magjax.eval.hints import edges, rotation_error_deg, seam_dynamics, spans
    from magjax.generation.hints import make_hint

    vs_hint, vs_floor, floor_vs_hint, seam_v = [], [], [], []
    for i, seed in b.pairs():
        seq, motion = b.test[i], b.motions[i]
        where = spans(motion.num_frames, 60, int(GAP_S * 30))
        if not where:
            continue
        hint = make_hint(gen, emptied(motion, where), motion.num_frames, frames=where, keep=False, join="decode")
        poses = gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, hint=hint, sampler=b.sampler).poses
        kept = hint.given.all(-1)
        vs_hint.append(rotation_error_deg(poses, motion.poses, frames=kept))
        vs_floor.append(rotation_error_deg(poses, floor[i][0], frames=kept))
        floor_vs_hint.append(rotation_error_deg(floor[i][0], motion.poses, frames=kept))
        seam_v.extend(seam_dynamics(b.joints(poses, seq), edges(kept))[0])
    parts = ("upper", "hands", "lower")
    return {"kept_vs_hint_deg": {p: _stat([r[p] for r in vs_hint]) for p in parts},
            "kept_vs_vae_floor_deg": {p: _stat([r[p] for r in vs_floor]) for p in parts},
            "vae_floor_vs_hint_deg": {p: _stat([r[p] for r in floor_vs_hint]) for p in parts},
            "seam_speed_max": round(max(seam_v), 3), "seam_speed_over_gt_p99": int(np.sum(np.asarray(seam_v) > b.p99_speed)),
            "edges": len(seam_v)}


def part_hints(b: Bench, gen, free_poses: dict) -> dict:
    """Each part kept on every frame: the other parts' local rotation error against the ground truth, hinted and
    free (same seed), and their ratio per (sequence, seed)."""
    from magjax.eval.hints import rotation_error_deg
    from magjax.generation.hints import make_hint

    out, specs = {}, gen.model.codec.specs
    for kept in gen.model.codec.parts:
        others = tuple(p for p in gen.model.codec.parts if p != kept)
        hinted, free, ratio = {p: [] for p in others}, {p: [] for p in others}, []
        for i, seed in b.pairs():
            seq, motion = b.test[i], b.motions[i]
            hint = make_hint(gen, motion, motion.num_frames, parts=(kept,))
            poses = gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, hint=hint, sampler=b.sampler).poses
            e_h = rotation_error_deg(poses, motion.poses, others, specs=specs)
            e_f = rotation_error_deg(free_poses[i, seed], motion.poses, others, specs=specs)
            for p in others:
                hinted[p].append(e_h[p])
                free[p].append(e_f[p])
            ratio.append(np.mean([e_h[p] for p in others]) / np.mean([e_f[p] for p in others]))
        out[f"keep {kept}"] = {"hinted_deg": {p: _stat(v) for p, v in hinted.items()},
                               "free_deg": {p: _stat(v) for p, v in free.items()}, "ratio_to_free": _stat(ratio)}
        print(json.dumps({"part hint": {f"keep {kept}": out[f"keep {kept}"]["ratio_to_free"]}}), flush=True)
    return out


def cost(b: Bench, gen) -> dict:
    """Warm wall time of ``Generator.generate`` on every held-out sequence with the 2-s in-filling hint and without."""
    from magjax.eval.hints import spans
    from magjax.generation.hints import make_hint

    hinted, plain = [], []
    for seq, motion in zip(b.test, b.motions, strict=True):
        n = motion.num_frames
        hint = make_hint(gen, motion, n, frames=spans(n, 60, int(GAP_S * 30)) or [(0, 1)], keep=False)
        for _ in range(2):  # the second call of each is timed (both programs compiled by the first)
            t0 = time.perf_counter()
            gen.generate(seq.audio, speaker=seq.speaker.index, seed=0, hint=hint, sampler=b.sampler)
            t1 = time.perf_counter()
            gen.generate(seq.audio, speaker=seq.speaker.index, seed=0, sampler=b.sampler)
            t2 = time.perf_counter()
        hinted.append(t1 - t0)
        plain.append(t2 - t1)
    return {"seconds_hinted": round(float(np.sum(hinted)), 3), "seconds_free": round(float(np.sum(plain)), 3)}


def run(run_dir: str, cache: str, *, seeds=(0, 1, 2), spans_s=SPANS_S, sampler=None, compare: dict | None = None,
        with_parts: bool = True) -> dict:
    from magjax.generation.generator import Generator
    from magjax.generation.sampling import SamplerConfig

    b = Bench(cache, sampler or SamplerConfig(), seeds)
    out: dict = {"sequences": len(b.test), "seeds": b.seeds, "frames": [m.num_frames for m in b.motions], "models": {},
                 "gt_speed_p99_m_per_s": round(b.p99_speed, 3), "gt_accel_p99_m_per_s2": round(b.p99_accel, 2)}
    for label, workdir in {"this run": run_dir, **(compare or {})}.items():
        gen = Generator.load(workdir)
        floor = b.floor(gen)
        free_poses = {(i, seed): gen.generate(b.test[i].audio, speaker=b.test[i].speaker.index, seed=seed, sampler=b.sampler).poses
                      for i, seed in b.pairs()}
        free = {k: b.joints(v, b.test[k[0]]) for k, v in free_poses.items()}
        row = {"in-filling": infilling(b, gen, free, floor, spans_s, with_decode=label == "this run")}
        if with_parts:
            row["part hints"] = part_hints(b, gen, free_poses)
        if label == "this run":
            row["cost"] = cost(b, gen)
        out["models"][label] = row
    return out


def main(argv=None) -> int:
    p = topic_parser("hints", __doc__)
    add_run_args(p)
    p.add_argument("--seeds", type=int, default=3, help="sampling seeds per held-out sequence (default 3)")
    p.add_argument("--spans", type=float, nargs="+", default=list(SPANS_S), metavar="S", help="in-filled span lengths, seconds")
    p.add_argument("--compare", nargs="+", default=[], metavar="NAME=RUN",
                   help="other stage-2 runs on the same stage 1 and cache, scored the same way (e.g. part_hints=runs/mmag_ph)")
    p.add_argument("--json", help="write the results here too")
    p.add_argument("--quick", action="store_true", help="CI smoke run: 2-s spans, one seed, no part hints, the quick sampler")
    args = p.parse_args(argv)
    if not args.demo and not (args.run and args.cache):
        p.error("give --demo DIR, or --run and --cache")
    if args.demo:
        args.evaluator = None
        run_dir, cache, _ = resolve_run(p, args, "")
    else:
        run_dir, cache = args.run, args.cache
    compare = dict(item.partition("=")[::2] for item in args.compare)
    for item in args.compare:
        if "=" not in item or not os.path.isdir(item.partition("=")[2]):
            p.error(f"--compare {item!r}: give NAME=RUN with RUN a stage-2 workdir")
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    from magjax.commands.demo import QUICK_SAMPLER

    chosen = dict(seeds=(0,), spans_s=(2.0,), sampler=QUICK_SAMPLER, with_parts=False) if args.quick \
        else dict(seeds=range(args.seeds), spans_s=tuple(args.spans))
    write_json(args.json, run(run_dir, cache, compare=compare, **chosen))
    return 0
