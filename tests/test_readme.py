"""The README's "magjax as a library" example runs as written."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow  # compiles each stage's init, loss and a sampler window (~45 s)
def test_library_example_runs(monkeypatch, tmp_path):
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## magjax as a library"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)  # the shipped configs resolve from anywhere
    exec(compile(code, "README.md", "exec"), {"__name__": "readme_example"})
