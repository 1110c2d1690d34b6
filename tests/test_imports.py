"""The package's import graph has no cycle, and its function-local imports are only the allowed ones.

Edges are read with ``ast`` from every ``import`` in ``magjax/`` (module level and inside functions):
``from magjax.a import b`` is an edge to ``magjax.a.b`` when that is a module, else to ``magjax.a``. An
import of a package's own submodules from inside the package does not count as an edge to the package.
"""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1] / "magjax"
# function-local imports keep an optional dependency off the import path, or the library off ``magjax --help``
OPTIONAL = {"torch", "transformers", "smplx", "fasttext", "tokenizers", "tensorboardX", "safetensors", "matplotlib",
            "selenium", "pytest"}  # selenium, pytest: the dev extra (the browser tests' Chromium; require_browser's skip)
# per-command imports: the CLI and its command groups import the library inside each handler, so ``--help`` is fast
LAZY_PREFIXES = ("magjax.cli", "magjax.commands.")
#: the rooms in data-path order: a module may import its own layer and those before it, never one after
LAYERS = (
    ("magjax.core",),  # conventions, body parts as data, errors, config, padding buckets, weight files
    ("magjax.body", "magjax.testing"),  # the skeleton and its geometry; random weights (``HELPERS_USED_BY`` says by whom)
    ("magjax.readers",),  # audio, TextGrid, BEAT2, SHOW, the synthetic corpus
    ("magjax.kernels",),  # CPU custom calls the models' products use
    ("magjax.models",),
    ("magjax.features",),
    ("magjax.data",),  # the feature cache and its loader
    ("magjax.trained",),  # the trained model as inference holds it, and its loader
    ("magjax.train",),
    ("magjax.generation",),
    ("magjax.torch_ref",),  # the twins and the parity run (it drives the training steps and the sampler)
    ("magjax.eval",),
    ("magjax.output",),  # render, export
    ("magjax.web",),  # the browser page's server: the motions drawn, generation behind it
    ("magjax.commands", "magjax.cli", "magjax.__main__", "magjax"),
)


#: the library modules that may import the test helpers (``magjax.testing``: random weights) besides tests/ and
#: scripts/: the parity run builds random twins of every module
HELPERS_USED_BY = ("magjax.torch_ref.parity",)
SCRIPTS = ROOT.parent / "scripts"


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _graph():
    mods = _modules()
    graph, local = {m: set() for m in mods}, []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        in_function = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(f)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
                tops = targets
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
                targets = subs + ([base] if len(subs) < len(node.names) else [])
                tops = [base]
            else:
                continue
            if id(node) in in_function:
                local.append((name, tops))
            for t in targets:
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name and not name.startswith(t + "."):
                    graph[name].add(t)
    return graph, local


def test_the_import_graph_has_no_cycle():
    graph, _ = _graph()
    state, stack = {}, []

    def visit(v):
        state[v] = "open"
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(w):] + [w]))
            if w not in state:
                visit(w)
        stack.pop()
        state[v] = "done"

    for v in sorted(graph):
        if v not in state:
            visit(v)


def test_function_local_imports_are_optional_dependencies():
    _, local = _graph()
    bad = [(m, t) for m, tops in local for t in tops if not m.startswith(LAZY_PREFIXES) and t.split(".")[0] not in OPTIONAL]
    assert not bad, f"hoist these imports to module level (or add the dependency to OPTIONAL with its reason): {bad}"


def layer_of(module: str) -> int:
    for i, rooms in enumerate(LAYERS):
        if any(module == r or module.startswith(r + ".") for r in rooms if r != "magjax") or module in rooms:
            return i
    raise AssertionError(f"{module} is in no layer of LAYERS: give its room a place in the data path")


def test_every_import_goes_down_the_layers():
    graph, _ = _graph()
    up = sorted(f"{m} (layer {layer_of(m)}) imports {t} (layer {layer_of(t)})" for m, ts in graph.items() for t in ts
                if layer_of(t) > layer_of(m))
    assert not up, "imports against the data path:\n" + "\n".join(up)


def test_the_layer_check_sees_an_upward_import():
    assert layer_of("magjax.models.mar") < layer_of("magjax.generation.engine") < layer_of("magjax.output.render")
    with pytest.raises(AssertionError, match="no layer"):
        layer_of("magjax.utils")


def test_the_checker_finds_a_cycle(tmp_path, monkeypatch):
    pkg = tmp_path / "magjax"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "a" / "x.py").write_text("from magjax.a import y\n")
    (pkg / "a" / "y.py").write_text("def f():\n    from magjax.a.x import g\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", pkg)
    try:
        test_the_import_graph_has_no_cycle()
    except AssertionError as exc:
        assert "magjax.a.x -> magjax.a.y -> magjax.a.x" in str(exc)
    else:
        raise AssertionError("the cycle x -> y -> x was not found")


def test_only_the_allowed_modules_import_the_test_helpers():
    graph, _ = _graph()
    users = sorted(m for m, ts in graph.items() for t in ts
                   if (t == "magjax.testing" or t.startswith("magjax.testing.")) and not m.startswith("magjax.testing"))
    assert set(users) <= set(HELPERS_USED_BY), f"the test helpers imported by {sorted(set(users) - set(HELPERS_USED_BY))}"
    helpers = {t for m, ts in graph.items() if m.startswith("magjax.testing") for t in ts}
    assert all(layer_of(t) <= layer_of("magjax.testing") for t in helpers), helpers


def _private_names_scripts_import() -> list[str]:
    """``from X import _name`` and ``module._name`` in scripts/, X a magjax module or another script (``scripts.*``)."""
    siblings = {"scripts"}
    bad = []
    for path in sorted(SCRIPTS.rglob("*.py")):
        tree = ast.parse(path.read_text())
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and (node.module.split(".")[0] in siblings | {"magjax"}):
                bad += [f"{path.name}: from {node.module} import {a.name}" for a in node.names if a.name.startswith("_")]
            elif isinstance(node, ast.Import):
                aliases |= {(a.asname or a.name) for a in node.names if a.name.split(".")[0] in siblings | {"magjax"}}
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases \
                    and node.attr.startswith("_") and not node.attr.startswith("__"):
                bad.append(f"{path.name}: {node.value.id}.{node.attr}")
    return bad


def test_scripts_use_only_public_names():
    """Benchmarks and tools time and call the library's (and each other's) public functions, never a private copy."""
    bad = _private_names_scripts_import()
    assert not bad, f"make these public (or move them into the library): {bad}"
