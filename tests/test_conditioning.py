"""Issue 5, point 7: the tiny config trained on the synthetic corpus listens to the audio.

Trains the shipped tiny configs (stage 1 ``vae,tiny`` 300 steps; stage 2 ``mag,tiny`` 800 steps) on the
default 12-minute synthetic corpus and evaluates the test split with ``magjax evaluate --controls``.
Measured on cpu-2c (BENCHMARKS.md): wrist-loudness r 0.56 from the true audio vs 0.06 from the same
audio shuffled in 1-s blocks (ground truth 0.54); FGD well below the still mean pose. BC is reported
but not asserted: on this corpus it barely separates even the ground truth from shuffled audio.
"""

import json

import pytest

from magjax.cli import main


def test_tiny_stage2_follows_the_audio(tmp_path):
    data, cache, runs = tmp_path / "data", tmp_path / "cache", tmp_path / "runs"
    q = ["--no-progress"]
    assert main(["make-data", "synthetic", "--out", str(data)]) == 0
    assert main(["prepare", "--data", str(data), "--out", str(cache), *q]) == 0
    common = [*q, "--config.train.eval_every=0", "--devices", "1"]
    assert main(["train", "vae", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data", str(cache), "--workdir", str(runs / "vae"),
                 *common]) == 0
    assert main(["train", "mmag", "--config", "configs/mag_beat2.py:mag,tiny", "--data", str(cache), "--vae", str(runs / "vae"),
                 "--workdir", str(runs / "mmag"), "--config.train.steps=800", "--config.optim.total_steps=800", *common]) == 0
    assert main(["train", "evaluator", "--config", "configs/fgd_evaluator.py:tiny", "--data", str(cache), "--workdir", str(runs / "fgd"),
                 "--config.train.steps=100", "--config.optim.total_steps=100", *common]) == 0
    out = tmp_path / "eval"
    assert main(["evaluate", "--checkpoint", str(runs / "mmag"), "--data", str(cache), "--evaluator", str(runs / "fgd"), "--controls",
                 "--num-iter", "8", "--steps", "25", "--out", str(out), *q]) == 0
    rows = {r["name"].split(" (")[0].split(",")[0]: r for r in json.loads((out / "evaluation.json").read_text())["rows"]}
    mag, shuffled, still = rows["MAG"], rows["same model"], rows["mean pose"]
    assert mag["wrist_loudness_r"] > 0.3 and mag["wrist_loudness_r"] > shuffled["wrist_loudness_r"] + 0.2
    assert mag["fgd"] < 0.6 * still["fgd"]
