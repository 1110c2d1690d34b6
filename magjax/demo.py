"""``magjax demo``: the main job on the built-in synthetic corpus, as far as the pipeline reaches.

Now: make the synthetic BEAT2-format corpus, read every sequence back through the BEAT2 reader, turn
one test sequence into per-part 6D rotations and back (forward kinematics, foot contact), prepare the
feature cache and draw a training batch from the loader. Later stages (MTA-VAE, MMAG, generation,
evaluation, rendering) join here as they land. Re-running reuses the corpus and the cache.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np

from magjax.body import default_body_model, foot_contact, forward_kinematics, merge_parts, split_parts
from magjax.data.beat2 import Beat2Corpus, Beat2DataConfig
from magjax.data.loader import train_batches
from magjax.data.prepare import PrepareConfig, prepare
from magjax.data.synthetic import SyntheticConfig, make_synthetic_corpus
from magjax.geometry import axis_angle_to_rot6d, geodesic_distance, rot6d_to_matrix, axis_angle_to_matrix


def _corpus(out: str, cfg: SyntheticConfig) -> tuple[str, bool]:
    root = os.path.join(out, "data")
    stamp = os.path.join(root, "README.txt")
    if os.path.exists(stamp) and json.dumps(dataclasses.asdict(cfg)) in open(stamp).read():
        return root, True
    make_synthetic_corpus(root, cfg)
    return root, False


def run_demo(out: str = "demo_out", quick: bool = False) -> dict:
    """Run the demo; returns the report it also writes to ``<out>/report.json``."""
    t0 = time.perf_counter()
    cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0) if quick else SyntheticConfig()
    os.makedirs(out, exist_ok=True)
    root, reused = _corpus(out, cfg)
    print(f"[1/4] synthetic corpus (not BEAT2): {root} ({'reused' if reused else 'written'})")
    corpus = Beat2Corpus(root)
    rows = corpus.summary()
    total = sum(r["minutes"] for r in rows)
    print(f"[2/4] read back {sum(r['sequences'] for r in rows)} sequences, {total:.1f} min:")
    for r in rows:
        print(f"      {r['split']:<6} {r['speaker']:<10} {r['sequences']:>3} seq  {r['minutes']:5.1f} min  {r['words']:>5} words")
    seq = corpus.load(corpus.ids("test")[0])
    poses = seq.motion.poses.reshape(-1, 55, 3)
    rot6d = axis_angle_to_rot6d(poses)
    body = default_body_model()
    joints = forward_kinematics(body, seq.motion.poses, seq.motion.betas, trans=seq.motion.trans)
    contact = foot_contact(joints)
    parts = split_parts(rot6d, seq.motion.trans, contact)
    back, _, _ = merge_parts(parts)
    err = geodesic_distance(rot6d_to_matrix(back), axis_angle_to_matrix(poses))
    keep = np.r_[0:22, 25:55]  # jaw and eyes are not part of the gesture parts
    report = {
        "corpus": root,
        "sequences": sum(r["sequences"] for r in rows),
        "minutes": round(total, 2),
        "test_sequence": seq.id,
        "part_dims": {k: int(v.shape[-1]) for k, v in parts.items()},
        "part_roundtrip_max_error_deg": float(np.degrees(np.asarray(err)[:, keep].max())),
        "foot_contact_fraction": float(np.asarray(contact).mean()),
        "wrist_height_range_m": float(np.ptp(np.asarray(joints)[:, 20:22, 1])),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    print(
        f"[3/4] {seq.id}: {seq.num_frames} frames -> parts {report['part_dims']}, round trip "
        f"{report['part_roundtrip_max_error_deg']:.1e} deg, feet in contact {100 * report['foot_contact_fraction']:.0f}% of frames"
    )
    cache = os.path.join(out, "cache")
    pcfg = PrepareConfig(window=32, stride=16, n_mfcc=13) if quick else PrepareConfig()
    t1 = time.perf_counter()
    manifest = prepare(Beat2DataConfig(root=root), pcfg, cache, progress=False)
    fields = ("upper", "hands", "lower", "mfcc", "onset_amp", "word_ids")
    batch = next(train_batches(cache, "train", fields, 8, seed=0, process_index=0, process_count=1))
    report["cache"] = cache
    report["windows"] = {k: v["windows"] for k, v in manifest["splits"].items()}
    report["batch_shapes"] = {k: list(v.shape) for k, v in batch.items()}
    print(f"[4/4] feature cache {cache} in {time.perf_counter() - t1:.1f} s: windows {report['windows']}; "
          f"a batch: {report['batch_shapes']}")
    report["seconds"] = round(time.perf_counter() - t0, 2)
    with open(os.path.join(out, "report.json"), "w") as fh:
        json.dump(report, fh, indent=1)
    print(f"report: {os.path.join(out, 'report.json')}  ({report['seconds']:.1f} s)")
    print("next stages (MTA-VAE, MMAG, generation, evaluation, rendering) are not built yet.")
    return report
