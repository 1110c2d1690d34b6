"""``python -m scripts.bench``: one command line over every benchmark module, each topic's flags its own."""

import pathlib
import subprocess
import sys

import pytest
from scripts_in_process import run_script

from scripts.bench.__main__ import TOPICS
from scripts.bench.sections import SECTIONS

ROOT = pathlib.Path(__file__).resolve().parents[1]
BENCH = ROOT / "scripts" / "bench"
#: the modules every topic shares (not topics themselves)
SHARED = {"__init__", "__main__", "sections", "timing", "fixtures", "models", "hardware", "web_load",
          "data", "features", "table3", "train", "generation", "sampling"}  # the sections' own modules


def test_every_module_is_a_topic_a_section_or_shared_and_none_is_long():
    modules = {p.stem for p in BENCH.glob("*.py")}
    assert modules == set(TOPICS) | SHARED, (sorted(modules - set(TOPICS) - SHARED), sorted(set(TOPICS) | SHARED - modules))
    assert not set(TOPICS) & set(SECTIONS)
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "scripts").rglob("*.py") if (n := len(p.read_text().splitlines())) > 300}
    assert not long, f"split these (300 lines at most): {long}"


@pytest.mark.parametrize("topic", TOPICS)
def test_each_topic_has_its_own_help(topic):
    res = run_script("bench", [topic, "--help"])
    assert res.returncode == 0 and f"usage: python -m scripts.bench {topic}" in res.stdout, res.stdout[:300] + res.stderr[-300:]


def test_the_command_lists_every_topic_and_refuses_an_unknown_one():
    res = run_script("bench", ["--help"])
    assert res.returncode == 0 and all(t in res.stdout for t in TOPICS + SECTIONS)
    res = run_script("bench", ["tabels"])
    assert res.returncode == 2 and "no topic or section 'tabels'" in res.stderr and "tables" in res.stderr
    res = run_script("bench", ["data", "--help"])
    assert res.returncode == 0 and "usage: python -m scripts.bench" in res.stdout and "fsdp" in res.stdout


def test_it_runs_as_the_readme_says_from_the_repository_root():
    res = subprocess.run([sys.executable, "-m", "scripts.bench", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert res.returncode == 0 and "python -m scripts.bench TOPIC" in res.stdout, res.stderr[-2000:]
