"""CI runs each benchmark at tiny size so the scripts never rot (no timing is asserted)."""

import json
import pathlib
import subprocess
import sys

from subprocess_env import single_device_env

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_bench_data_quick(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "data", "--quick", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT, env=single_device_env())
    assert res.returncode == 0, res.stderr
    rows = json.loads(out.read_text())["rows"]
    assert {r["benchmark"] for r in rows} >= {"synthetic corpus generation", "forward kinematics (jit, 55 joints)"}
    assert all(r["value"] > 0 for r in rows)


def test_bench_features_quick(tmp_path):
    import pytest

    pytest.importorskip("transformers")
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "features", "--quick", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT, env=single_device_env())
    assert res.returncode == 0, res.stderr
    names = {r["benchmark"] for r in json.loads(out.read_text())["rows"]}
    assert {"MFCC (40)", "HuBERT tiny (random weights, torch CPU)", "HuBERT tiny (random weights, magjax Flax, jit CPU)"} <= names


def test_reproduce_tables_quick(tmp_path):
    """Table 1 and one Table 4 row end to end at smoke size (a few steps each); the table has every row."""
    import pytest

    pytest.importorskip("transformers")  # the random CLAP behind the MTA-VAE row
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_tables.py"), "--out", str(tmp_path / "t"), "--quick",
                          "--tables", "1", "--devices", "1"], capture_output=True, text=True, cwd=ROOT, env=single_device_env())
    assert res.returncode == 0, res.stderr[-3000:]
    text = (tmp_path / "t" / "tables.md").read_text()
    assert "| MAG (VAE) |" in text and "| MAG (MTA-VAE) |" in text and "| ground truth |" in text
    assert "synthetic corpus (not BEAT2)" in text and "random-weight tiny CLAP" in text
    data = json.loads((tmp_path / "t" / "tables.json").read_text())
    assert set(data) == {"mmag_mag_on_vae", "mmag_mag_on_mta_vae"}
    # re-running skips every finished step
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_tables.py"), "--out", str(tmp_path / "t"), "--quick",
                          "--tables", "1", "--devices", "1"], capture_output=True, text=True, cwd=ROOT, env=single_device_env())
    assert res.returncode == 0 and "$ magjax train" not in res.stdout


def _bench(tmp_path, *args):
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), *args, "--quick", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT, env=single_device_env())
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    return {(r["size"] if args[0] == "scaling" else r["benchmark"]): r for r in rows}  # scaling: one row per length


def test_bench_sampling_quick(tmp_path):
    import pytest

    pytest.importorskip("torch")
    rows = _bench(tmp_path, "sampling")
    warm = rows["5 s of speech -> BEAT2 npz (Generator.generate), warm"]
    assert warm["value"] > 0 and warm["rtf"] > 0
    assert sum(r["share"] for k, r in rows.items() if k.startswith("split: ")) > 0.3  # the parts add up to a good share
    assert rows["one window (torch reference sampler, eager, same draws)"]["jax_speedup"] > 0


def test_bench_train_quick(tmp_path):
    import pytest

    pytest.importorskip("torch")
    rows = _bench(tmp_path, "train")
    for name in ("MTA-VAE", "MMAG"):
        ours = rows[f"{name} train step, magjax (jit)"]
        assert ours["value"] > 0 and ours["gflop_per_step"] > 0 and 0 < ours["of_ceiling"]
        assert rows[f"{name} train step, torch reference (eager)"]["jax_speedup"] > 0


def test_bench_train_scaling_and_parallel_quick(tmp_path):
    rows = _bench(tmp_path, "train_scaling")
    assert {"MTA-VAE train step (magjax jit)", "MMAG train step (magjax jit)"} <= set(rows)
    rows = _bench(tmp_path, "parallel")
    diff = rows["8-device vs 1-device step: max |params diff| after 3 steps"]
    assert diff["value"] < 1e-4 and diff["loss_max_rel_diff"] < 1e-5  # the sharded step computes the same numbers


def test_bench_scaling_quick(stage2, tiny_corpus, tmp_path):
    wav = sorted((tiny_corpus / "wave16k").glob("*.wav"))[0]
    rows = _bench(tmp_path, "scaling", "--run", str(stage2 / "mmag"), "--audio", str(wav))
    assert set(rows) == {"5 s audio", "10 s audio"}
    assert all(r["value"] > 0 and r["peak_rss_mb"] > 0 for r in rows.values())
