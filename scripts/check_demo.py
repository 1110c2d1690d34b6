"""Does a finished ``magjax demo`` (full size) show what BENCHMARKS.md says it shows? Reads its report.

    magjax demo --out demo_out && python scripts/check_demo.py demo_out

The claims: stage 1 is past the hands VAE's plateau (test reconstruction < 1.5 deg/joint and < 0.1 x the
untrained model's); stage 2 follows the audio (the wrist height follows loudness, r > 0.25, and the same
model on its audio and words shuffled by phrase loses > 0.25 of that r); its FGD is below 0.4 x the still
mean pose's; BC is in (0, 1) and the diversity above half the ground truth's; the face follows the speech
(the jaw's opening against the loudness, lip-sync r > 0.4, and the shuffled-audio control loses > 0.3 of it)
and its coefficients are nearer the ground truth's than the still training mean's; the video is 30 s long
with sound. The test suite runs ``magjax demo --quick`` (the same path at tiny size); these claims need
the full run's 1500 + 800 steps (about 4-10 minutes on 2 cores), so they are checked here. Exit 0 when all
pass, 1 when one fails, 2 when the report is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def claims(report: dict) -> list[tuple[str, bool, str]]:
    """(claim, holds, measured) for each claim of the full demo."""
    s1, rows = report["stage1"], report["evaluation"]["rows"]
    mag, shuffled = rows["MAG (this checkpoint)"], rows["same model, audio and words shuffled by phrase"]
    still, truth = rows["mean pose (training mean, held still)"], rows["ground truth"]
    return [
        ("full size: 24 sequences, stage 1 1500 steps, stage 2 800 steps",
         report["sequences"] == 24 and s1["steps"] == 1500 and report["stage2"]["steps"] == 800,
         f"{report['sequences']} / {s1['steps']} / {report['stage2']['steps']}"),
        ("stage 1 test reconstruction < 1.5 deg/joint and < 0.1 x untrained",
         s1["test_angle_deg"] < 1.5 and s1["test_angle_deg"] < 0.1 * s1["untrained_angle_deg"],
         f"{s1['test_angle_deg']:.2f} (untrained {s1['untrained_angle_deg']:.1f})"),
        ("wrist height follows loudness: r > 0.25", mag["wrist_loudness_r"] > 0.25, f"{mag['wrist_loudness_r']:+.3f}"),
        ("shuffled audio and words lose > 0.25 of that r", mag["wrist_loudness_r"] > shuffled["wrist_loudness_r"] + 0.25,
         f"{shuffled['wrist_loudness_r']:+.3f}"),
        ("FGD < 0.4 x the still mean pose's", mag["fgd"] < 0.4 * still["fgd"], f"{mag['fgd']:.4f} vs {still['fgd']:.4f}"),
        ("ground truth FGD ~ 0", truth["fgd"] < 1e-6, f"{truth['fgd']:.1e}"),
        ("BC in (0, 1); diversity > 0.5 x ground truth's", 0.0 < mag["bc"] < 1.0 and mag["diversity"] > 0.5 * truth["diversity"],
         f"BC {mag['bc']:.3f}, diversity {mag['diversity']:.2f} vs {truth['diversity']:.2f}"),
        ("lip sync: r > 0.4, and shuffled audio and words lose > 0.3 of it",
         mag["lip_sync_r"] > 0.4 and mag["lip_sync_r"] > shuffled["lip_sync_r"] + 0.3,
         f"{mag['lip_sync_r']:+.3f} vs {shuffled['lip_sync_r']:+.3f}"),
        ("face coefficients nearer the ground truth than the still mean's", mag["face_coef_mse"] < still["face_coef_mse"],
         f"{mag['face_coef_mse']:.4f} vs {still['face_coef_mse']:.4f}"),
        ("a 30-s video with sound", abs(report["video"]["seconds"] - 30.0) < 0.1 and bool(report["video"]["audio"]),
         f"{report['video']['seconds']:.1f} s, audio {report['video']['audio']}"),
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", nargs="?", default="demo_out", help="the demo's --out folder")
    args = p.parse_args(argv)
    path = os.path.join(args.out, "report.json")
    if not os.path.isfile(path):
        print(f"check_demo: error: {path} not found; run: magjax demo --out {args.out}", file=sys.stderr)
        return 2
    with open(path) as fh:
        report = json.load(fh)
    results = claims(report)
    for claim, holds, measured in results:
        print(f"{'pass' if holds else 'FAIL'}  {claim}: {measured}")
    return 0 if all(h for _, h, _ in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
