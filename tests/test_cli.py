import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from magjax.cli import main
from magjax.core.errors import DataError

ROOT = pathlib.Path(__file__).resolve().parents[1]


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
    with pytest.raises(DataError, match="data root not found"):  # --debug: the error itself, with its traceback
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
def test_demo_runs_end_to_end(tmp_path):
    """README command 1's job at tiny size (``magjax demo --quick``: the same eight steps as the full demo, a
    2 x 3-clip corpus, 60 + 60 training steps): every artifact is written and a second run reuses them. The
    full demo's quality claims need its 1500 + 800 steps: scripts/check_demo.py checks them (BENCHMARKS.md)."""
    out = tmp_path / "demo"
    # a child process, as README command 1 runs it
    demo = lambda: subprocess.run([sys.executable, "-m", "magjax", "demo", "--quick", "--out", str(out)], capture_output=True, text=True)
    res = demo()
    assert res.returncode == 0, res.stderr[-3000:]
    first = res.stdout
    assert "(written)" in first and "[8/8] video with sound" in first
    report = json.loads((out / "report.json").read_text())
    assert report["sequences"] == 6 and report["part_dims"] == {"upper": 78, "hands": 180, "lower": 61, "face": 106}
    assert report["part_roundtrip_max_error_deg"] < 1e-3 and report["face_roundtrip_max_error"] < 1e-6
    assert report["batch_shapes"]["upper"] == [8, 32, 78]
    stage1 = report["stage1"]
    assert stage1["steps"] == 60 and stage1["test_angle_deg"] < stage1["untrained_angle_deg"]
    from magjax.readers.beat2 import load_motion

    outputs = report["stage2"]["outputs"]
    assert report["stage2"]["steps"] == 60 and len(outputs) == 2
    assert load_motion(outputs[0]).num_frames == 360  # 12 s of test audio -> 12 s of motion
    rows = report["evaluation"]["rows"]
    assert len(rows) == 5 and "FGD x10" in first and "| MAG (this checkpoint) |" in first  # the table is printed
    assert "lip-sync r (higher)" in first and rows["ground truth"]["lip_sync_r"] > 0.6  # with the face's columns
    generated = load_motion(outputs[0])
    assert np.abs(generated.expressions).max() > 0  # the face generated with the body
    still, truth = rows["mean pose (training mean, held still)"], rows["ground truth"]
    assert truth["fgd"] < 1e-6 < still["fgd"] and 0.0 < rows["MAG (this checkpoint)"]["bc"] < 1.0
    import imageio_ffmpeg

    frames, _ = imageio_ffmpeg.count_frames_and_secs(report["video"]["path"])
    assert frames == 90 and report["video"]["audio"]  # --quick renders 3 s
    assert pathlib.Path(report["video"]["still"]).stat().st_size > 1000
    res = demo()
    assert res.returncode == 0 and "(reused)" in res.stdout
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "check_demo.py"), str(out)], capture_output=True, text=True)
    assert res.returncode == 1 and "FAIL  full size" in res.stdout  # the checker reads the report, and --quick is not full size


def test_check_demo_passes_the_full_demo_and_names_a_miss(tmp_path):
    """scripts/check_demo.py on the full demo's report (the numbers BENCHMARKS.md gives) passes; one claim
    missed is named and exits 1; no report is one line, exit 2."""
    face = lambda mse, r: {"face_coef_mse": mse, "face_coef_lvd": 0.016, "lip_sync_r": r}
    rows = {"MAG (this checkpoint)": {"fgd": 0.0105, "bc": 0.75, "diversity": 5.75, "wrist_loudness_r": 0.45, **face(0.002, 0.77)},
            "same model, audio and words shuffled by phrase": {"fgd": 0.03, "bc": 0.74, "diversity": 5.0, "wrist_loudness_r": 0.02,
                                                               **face(0.0055, 0.03)},
            "mean pose (training mean, held still)": {"fgd": 0.09, "bc": 0.1, "diversity": 0.0, "wrist_loudness_r": 0.0,
                                                      **face(0.0033, 0.0)},
            "ground truth": {"fgd": 0.0, "bc": 0.63, "diversity": 6.86, "wrist_loudness_r": 0.5, **face(0.0, 0.74)}}
    report = {"sequences": 24, "stage1": {"steps": 1500, "test_angle_deg": 1.2, "untrained_angle_deg": 40.0},
              "stage2": {"steps": 800}, "evaluation": {"rows": rows}, "video": {"seconds": 30.0, "audio": True}}
    script = [sys.executable, str(ROOT / "scripts" / "check_demo.py"), str(tmp_path)]
    (tmp_path / "report.json").write_text(json.dumps(report))
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.count("pass  ") == 10, res.stdout
    report["stage1"].update(test_angle_deg=0.5, untrained_angle_deg=12.0)  # under 1.5 and under 0.1 x untrained: holds
    (tmp_path / "report.json").write_text(json.dumps(report))
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.count("pass  ") == 10, res.stdout
    report["stage1"].update(test_angle_deg=1.2, untrained_angle_deg=10.0)  # under 1.5, not under 0.1 x untrained
    (tmp_path / "report.json").write_text(json.dumps(report))
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 1 and "FAIL  stage 1 test reconstruction" in res.stdout and res.stdout.count("FAIL") == 1
    report["stage1"].update(test_angle_deg=1.2, untrained_angle_deg=40.0)
    rows["same model, audio and words shuffled by phrase"]["wrist_loudness_r"] = 0.3
    (tmp_path / "report.json").write_text(json.dumps(report))
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 1 and "FAIL  shuffled audio and words lose" in res.stdout and res.stdout.count("FAIL") == 1
    rows["same model, audio and words shuffled by phrase"]["wrist_loudness_r"] = 0.02
    rows["same model, audio and words shuffled by phrase"]["lip_sync_r"] = 0.6  # the mouth follows shuffled audio as well
    (tmp_path / "report.json").write_text(json.dumps(report))
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 1 and "FAIL  lip sync" in res.stdout and res.stdout.count("FAIL") == 1
    (tmp_path / "report.json").unlink()
    res = subprocess.run(script, capture_output=True, text=True)
    assert res.returncode == 2 and "report.json not found" in res.stderr and res.stderr.count("\n") == 1


def test_python_dash_m_help():
    res = subprocess.run([sys.executable, "-m", "magjax", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "demo" in res.stdout and "make-data" in res.stdout
    res = subprocess.run([sys.executable, "-m", "magjax", "make-data", "synthetic", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--minutes" in res.stdout


def test_sampler_presets_and_flags_over_them():
    """``--preset`` names a whole sampler setting; a flag given beside it replaces that field only; an
    unknown preset is an argparse error naming the choices."""
    import argparse

    from magjax.commands.args import add_sampler_args, sampler_config
    from magjax.generation.sampling import PRESETS, SamplerConfig

    p = argparse.ArgumentParser()
    add_sampler_args(p)
    assert sampler_config(p.parse_args([])) == SamplerConfig() == PRESETS["mar"]
    assert sampler_config(p.parse_args(["--preset", "live"])) == SamplerConfig(num_iter=6, diffusion_steps="10")
    assert sampler_config(p.parse_args(["--preset", "live", "--steps", "5", "--method", "ddim"])) == \
        SamplerConfig(num_iter=6, diffusion_steps="5", method="ddim")
    assert sampler_config(p.parse_args(["--num-iter", "3", "--cfg", "2"])) == SamplerConfig(num_iter=3, cfg=2.0)
    assert PRESETS["live"].describe() == "--num-iter 6 --steps 10"  # the head's own method
    assert SamplerConfig(method="heun", diffusion_steps="4").describe() == "--num-iter 16 --steps 4 --method heun"
    with pytest.raises(SystemExit):
        p.parse_args(["--preset", "nope"])
