"""The scripts' smoke runs in the test process: ``run_script("bench", ["face", ...])`` calls ``python -m
scripts.bench``'s ``main(argv)`` here (``script_module("wheelhouse")``: a tool's module), stdout and stderr
captured, so every smoke run shares the suite's imports, its jitted
library functions and its persistent compilation cache (same device topology: one cache key) instead of
paying a fresh interpreter each."""

import contextlib
import dataclasses
import importlib
import io
import math
import sys


@dataclasses.dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def script_module(name: str):
    """The module ``python -m scripts.NAME`` runs (a package's ``__main__``); the repository root is on the path
    (pytest's ``pythonpath``)."""
    module = importlib.import_module(f"scripts.{name}")
    return importlib.import_module(f"scripts.{name}.__main__") if hasattr(module, "__path__") else module


def run_script(name: str, argv: list[str]) -> Result:
    """``python -m scripts.NAME ARGV`` as a call: its exit status (``SystemExit`` taken as
    the interpreter would: a message is printed to stderr, status 1) and what it printed."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = script_module(name).main([str(a) for a in argv])
        except SystemExit as exc:
            code = exc.code
            if not isinstance(code, int):
                if code is not None:
                    print(code, file=sys.stderr)
                code = 0 if code is None else 1
    return Result(int(code or 0), out.getvalue(), err.getvalue())


# share: a part of generation timed alone over the whole; at tiny size a part run alone (each phase and round its
# own call) can take longer than inside the whole's fused program, and beside the suite's other worker much longer
# (the denoiser chains 1.92 of the whole in one CI run at 513d0a4, 1.13 in others): the bound catches a unit slip
# (a part in ms over a whole in s is ~1000), not a speed, which no test asserts
RATIOS = {"jax_speedup": (0.01, 1e3), "of_ceiling": (0.0, 1.5), "share": (0.0, 5.0), "cost_vs_batch_1": (0.1, 100.0),
          "vs_one_file": (0.1, 100.0), "rtf": (0.0, 1e4), "vs_one_phase": (0.1, 100.0)}


def check_rows(rows: list[dict]) -> None:
    """What BENCHMARKS.md quotes is there and sane: every row names its benchmark, size, value and unit; every
    number is finite; measured values are positive (differences non-negative); ratios lie in their range."""
    for r in rows:
        assert {"benchmark", "size", "value", "unit"} <= set(r), r
        for k, v in r.items():
            if isinstance(v, float):
                assert math.isfinite(v), (r["benchmark"], k, v)
        if isinstance(r["value"], (int, float)) and not isinstance(r["value"], bool):
            assert r["value"] >= 0 if r["unit"] == "abs" else r["value"] > 0, (r["benchmark"], r["value"])
        for k, (lo, hi) in RATIOS.items():
            if k in r:
                assert lo < r[k] <= hi, (r["benchmark"], k, r[k])
