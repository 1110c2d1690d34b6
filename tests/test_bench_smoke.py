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
    assert {"MFCC (40)", "HuBERT tiny (random weights, torch CPU)"} <= names
