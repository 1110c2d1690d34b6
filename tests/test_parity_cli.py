import json

import pytest

pytest.importorskip("torch")

from magjax.cli import main  # noqa: E402
from magjax.torch_ref import parity  # noqa: E402


def test_magjax_parity_prints_an_all_pass_table(tmp_path, capsys):
    """The command over the library's checks (tests/test_parity.py runs every one of them): a table, a
    summary line and the JSON rows; with no --modules it runs all of them."""
    assert set(parity.CHECKS) == {"vae", "diffloss", "mmag", "fgd", "hubert", "sampler", "train"}
    assert main(["parity", "--modules", "diffloss,fgd", "--json", str(tmp_path / "p.json")]) == 0
    out = capsys.readouterr().out
    rows = json.loads((tmp_path / "p.json").read_text())
    names = {r["module"] for r in rows}
    assert {"diffusion head (SimpleMLPAdaLN, eps and variance)", "DDIM step (eta 0.5, respaced)",
            "FGD evaluator (EMAGE AESKConv_240_100, converted)"} <= names
    assert all(r["ok"] for r in rows) and f"{len(rows)} of {len(rows)} pass" in out and "| pass |" in out


def test_magjax_parity_fails_loudly(monkeypatch, capsys):
    bad = lambda seed: [parity._compare("broken module", [1.0, 2.0], [1.0, 2.5], 1e-5)]
    monkeypatch.setitem(parity.CHECKS, "broken", bad)
    assert main(["parity", "--modules", "broken"]) == 1
    assert "FAILED: broken module" in capsys.readouterr().out
    assert main(["parity", "--modules", "nope"]) == 2
    assert "unknown parity modules ['nope']" in capsys.readouterr().err


def test_parity_help_names_every_check():
    """``magjax parity --help`` lists exactly the checks ``magjax.torch_ref.parity`` runs."""
    from magjax.commands.tools import PARITY_MODULES
    from magjax.torch_ref.parity import CHECKS

    assert tuple(CHECKS) == PARITY_MODULES
