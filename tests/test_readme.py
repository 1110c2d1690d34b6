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


def test_the_layout_lists_every_module_of_the_tree():
    """Each room line of the README's Layout (``magjax/room/  [a, b, ...]  what it holds``) names exactly the
    modules in that folder, and every folder of magjax/ has a line."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Layout\n.*?```\n(.*?)```", text, re.S).group(1)
    listed = {m.group(1): {n.strip() for n in m.group(2).split(",")}
              for m in re.finditer(r"^magjax/(\w+)/\s+\[([^\]]*)\]", block, re.M)}
    rooms = {p.name: {f.stem for f in p.glob("*.py") if f.stem != "__init__"}
             for p in (ROOT / "magjax").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert listed == rooms, {r: (sorted(listed.get(r, ())), sorted(rooms.get(r, ()))) for r in listed.keys() | rooms.keys()
                             if listed.get(r) != rooms.get(r)}
    top = {f.name for f in (ROOT / "magjax").glob("*.py")} - {"__init__.py", "__main__.py"}
    assert all(f"magjax/{f}" in block for f in top), top


def _command_lines(text: str):
    """The ``magjax ...`` command lines of the bash blocks of ``text``: comments and pipes cut off, a synopsis's
    optional ``[--flag X | --other Y]`` taken as its first choice, ``$VARIABLES`` as 0."""
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\[([^\]|]*)(\|[^\]]*)?\]", r"\1", line.split(" #")[0])
            line = re.sub(r"\$\w+", "0", line)
            for part in line.split("|"):
                part = part.split(" #")[0].strip()
                if part.startswith("magjax "):
                    yield part


@pytest.mark.parametrize("page", ["README.md", *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs").glob("*.md"))])
def test_every_command_line_of_the_docs_parses(page):
    """Every ``magjax`` command a user would copy from the README and docs/ names a real command with real
    flags (argparse accepts it); what the commands then do is the rest of the suite's business."""
    import shlex

    from magjax.cli import _split_overrides, build_parser
    from magjax.core.config import load_config

    parser = build_parser()
    lines = list(_command_lines((ROOT / page).read_text()))
    for line in lines:
        argv, _ = _split_overrides(shlex.split(line)[1:])
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:
            raise AssertionError(f"{page}: `{line}` does not parse") from exc
        if "--config" in argv and args.config.startswith("configs/"):  # the named config file and variants exist
            what = getattr(args, "stage", None) or getattr(args, "kind", None)
            command = args.command + ("" if args.command not in ("train", "make-data") else " " + what)
            load_config(args.config, command=command)
    if page == "README.md":
        assert len(lines) >= 12


@pytest.mark.slow  # the batches and the FK compile (~20 s)
def test_the_python_of_the_docs_runs(tiny_corpus, tiny_cache, tmp_path, monkeypatch):
    """The docs' Python blocks, page by page in one namespace, run as written against the tiny corpus and cache
    (laid where the blocks look: data/synthetic, cache/synthetic)."""
    for name, target in (("data", tiny_corpus), ("cache", tiny_cache)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "synthetic").symlink_to(target)
    monkeypatch.chdir(tmp_path)
    pages = sorted((ROOT / "docs").glob("*.md"))
    ran = 0
    for page in pages:
        namespace = {"__name__": "docs_example"}
        for block in re.findall(r"```python\n(.*?)```", page.read_text(), re.S):
            exec(compile(block, str(page.relative_to(ROOT)), "exec"), namespace)
            ran += 1
    assert ran >= 3
