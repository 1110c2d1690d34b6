"""CI runs each benchmark at tiny size so the scripts never rot (no timing is asserted)."""

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_bench_data_quick(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "data", "--quick", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    rows = json.loads(out.read_text())["rows"]
    assert {r["benchmark"] for r in rows} >= {"synthetic corpus generation", "forward kinematics (jit, 55 joints)"}
    assert all(r["value"] > 0 for r in rows)


def test_bench_features_quick(tmp_path):
    import pytest

    pytest.importorskip("transformers")
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench.py"), "features", "--quick", "--json", str(out)],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    names = {r["benchmark"] for r in json.loads(out.read_text())["rows"]}
    assert {"MFCC (40)", "HuBERT tiny (random weights, torch CPU)", "HuBERT tiny (random weights, magjax Flax, jit CPU)"} <= names


def test_reproduce_tables_quick(tmp_path):
    """Table 1 and one Table 4 row end to end at smoke size (a few steps each); the table has every row."""
    import pytest

    pytest.importorskip("transformers")  # the random CLAP behind the MTA-VAE row
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_tables.py"), "--out", str(tmp_path / "t"), "--quick",
                          "--tables", "1"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    text = (tmp_path / "t" / "tables.md").read_text()
    assert "| MAG (VAE) |" in text and "| MAG (MTA-VAE) |" in text and "| ground truth |" in text
    assert "synthetic corpus (not BEAT2)" in text and "random-weight tiny CLAP" in text
    data = json.loads((tmp_path / "t" / "tables.json").read_text())
    assert set(data) == {"mmag_mag_on_vae", "mmag_mag_on_mta_vae"}
    # re-running skips every finished step
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_tables.py"), "--out", str(tmp_path / "t"), "--quick",
                          "--tables", "1"], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0 and "$ magjax train" not in res.stdout
