import json
import pathlib
import subprocess
import sys

import pytest
from subprocess_env import single_device_env

from magjax.cli import main


def test_make_data_and_info(tmp_path, capsys):
    out = tmp_path / "syn"
    assert main(["make-data", "synthetic", "--out", str(out), "--config", "configs/synthetic.py:tiny", "--speakers", "1"]) == 0
    assert "not BEAT2" in capsys.readouterr().out
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 sequences listed" in text and "1_alpha" in text and "test" in text


def test_errors_are_one_line_with_exit_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("magjax: error: data root not found") and err.count("\n") == 1 and "Traceback" not in err
    assert main(["make-data", "synthetic", "--out", str(tmp_path / "x"), "--config.nokey=1"]) == 2
    assert "unknown config key 'nokey'" in capsys.readouterr().err
    with pytest.raises(Exception):
        main(["--debug", "info", str(tmp_path / "missing")])


@pytest.mark.parametrize("argv, expected", [
    (["prepare", "--config", "configs/mag_beat2.py:tiny", "--data", "d", "--out", "o"],
     "is the config of `magjax train mmag`, not of `magjax prepare`; give configs/prepare.py[:variant]"),
    (["train", "vae", "--config", "configs/prepare.py:tiny", "--data", "d", "--workdir", "w"],
     "is the config of `magjax prepare`, not of `magjax train vae`; give configs/mtavae_beat2.py[:variant]"),
    (["train", "mmag", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data", "d", "--vae", "v", "--workdir", "w"],
     "is the config of `magjax train vae`, not of `magjax train mmag`"),
    (["info", "--config", "configs/fgd_evaluator.py"], "is the config of `magjax train evaluator`, not of `magjax info`"),
])
def test_a_config_given_to_the_wrong_command_is_one_line(argv, expected, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the shipped configs resolve from any directory
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("magjax: error: ") and expected in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.slow
def test_demo_runs_end_to_end_and_stage2_follows_the_audio(tmp_path):
    """README command 1's job, whole (``magjax demo``: 12-min synthetic corpus, stage 1 1500 steps, stage 2 800
    steps, FGD evaluator, ``evaluate --controls``, a 30-s video with sound), and the evidence that the tiny
    stage 2 listens (BENCHMARKS.md, "Does stage 2 listen?"): hands rise with loudness as in the data, the
    same model on its audio and words shuffled by phrase loses that, FGD is far below the still mean
    pose's, stage 1 is past the hands VAE's plateau (< 1.5 deg/joint; ~2.75 before it), and on 56 held-out
    sequences motion from the true audio and words has a higher BC than motion from the same audio and
    words shuffled by phrase (``held_out_bc_gap``; the demo's own 4 test sequences are too few to show it)."""
    out = tmp_path / "demo"
    # a child process, as README command 1 runs it (without the suite's 8 fake devices)
    demo = lambda: subprocess.run([sys.executable, "-m", "magjax", "demo", "--out", str(out)], capture_output=True, text=True,
                                  env=single_device_env())
    res = demo()
    assert res.returncode == 0, res.stderr[-3000:]
    first = res.stdout
    assert "(written)" in first
    report = json.loads((out / "report.json").read_text())
    assert report["sequences"] == 24 and report["part_dims"] == {"upper": 78, "hands": 180, "lower": 61}
    assert report["part_roundtrip_max_error_deg"] < 1e-3
    assert report["batch_shapes"]["upper"] == [8, 64, 78]
    stage1 = report["stage1"]
    assert stage1["steps"] == 1500 and stage1["test_angle_deg"] < 1.5 < 0.1 * stage1["untrained_angle_deg"]
    from magjax.data.beat2 import load_motion

    outputs = report["stage2"]["outputs"]
    assert report["stage2"]["steps"] == 800 and len(outputs) == 4
    assert load_motion(outputs[0]).num_frames == 900  # 30 s of test audio -> 30 s of motion
    rows = report["evaluation"]["rows"]
    assert len(rows) == 5 and "FGD x10" in first and "| MAG (this checkpoint) |" in first  # the table is printed
    mag, shuffled = rows["MAG (this checkpoint)"], rows["same model, audio and words shuffled by phrase"]
    still, truth = rows["mean pose (training mean, held still)"], rows["ground truth"]
    assert truth["fgd"] < 1e-6 < still["fgd"]
    assert mag["wrist_loudness_r"] > 0.25 and mag["wrist_loudness_r"] > shuffled["wrist_loudness_r"] + 0.25
    assert mag["fgd"] < 0.4 * still["fgd"]
    assert 0.0 < mag["bc"] < 1.0 and mag["diversity"] > 0.5 * truth["diversity"]  # 5.75 vs 6.86 (2.7 on an unconverged stage 1)
    import imageio_ffmpeg

    frames, seconds = imageio_ffmpeg.count_frames_and_secs(report["video"]["path"])
    assert frames == 900 and report["video"]["audio"]
    assert pathlib.Path(report["video"]["still"]).stat().st_size > 1000
    gaps = held_out_bc_gap(out / "data", out / "runs" / "mmag", tmp_path / "more")
    assert len(gaps) == 56 and gaps.mean() > 0.0, gaps.mean()  # +0.0099 +- 0.0047, 34 of 56 > 0 (BENCHMARKS.md)
    res = demo()
    assert res.returncode == 0 and "(reused)" in res.stdout


def held_out_bc_gap(root, checkpoint, more, minutes: float = 9.0):
    """BC(motion from the true audio and words) - BC(motion from the same audio and words shuffled by phrase)
    of each held-out sequence, both against the true audio, one sample each (seed 0). The corpus
    of the demo's seed with ``minutes`` per speaker repeats the demo's six clips per speaker and adds more
    for the same speakers and styles, never trained on: with the demo's val and test clips, 4 x 14 = 56 x
    30 s. Returns the gap of each sequence [N]."""
    import numpy as np

    from magjax.body import default_body_model, forward_kinematics
    from magjax.data.beat2 import Beat2Corpus
    from magjax.data.configs import SyntheticConfig
    from magjax.data.synthetic import make_synthetic_corpus
    from magjax.eval.metrics import beat_consistency, mean_joint_speed
    from magjax.eval.shuffle import shuffle
    from magjax.generation.generator import Generator

    demo = Beat2Corpus(root)
    make_synthetic_corpus(more, SyntheticConfig(minutes=minutes))
    held = Beat2Corpus(more)
    first = demo.ids("test")[0]  # the premise: the larger corpus repeats the demo's clips
    assert np.array_equal(held.load(first).audio, demo.load(first).audio)
    body = default_body_model()
    mean_vel = mean_joint_speed(demo, "train", body)
    trained = set(demo.ids("train"))
    gen = Generator.load(str(checkpoint))
    gaps = []
    for i in [i for i in held.ids() if i not in trained]:
        s = held.load(i)
        own = gen.generate(s.audio, speaker=s.speaker.index, words=s.words, seed=0)
        audio, words, _ = shuffle(s.audio, s.words, how="phrases", seed=0)
        control = gen.generate(audio, speaker=s.speaker.index, words=words, seed=0)
        bc = [beat_consistency(np.asarray(forward_kinematics(body, m.poses, s.motion.betas)), s.audio, mean_velocity=mean_vel)
              for m in (own, control)]
        gaps.append(bc[0] - bc[1])
    return np.asarray(gaps)


def test_python_dash_m_help():
    res = subprocess.run([sys.executable, "-m", "magjax", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "demo" in res.stdout and "make-data" in res.stdout
    res = subprocess.run([sys.executable, "-m", "magjax", "make-data", "synthetic", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--minutes" in res.stdout
