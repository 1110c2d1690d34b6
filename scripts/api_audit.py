"""Every JAX, Flax, optax and orbax name magjax uses, resolved against the installed releases.

    python scripts/api_audit.py              # the table on stdout; exit 1 when a name is missing or deprecated
    python scripts/api_audit.py --out audit.md
    python scripts/api_audit.py --jax-src ~/src/jax   # also: a JAX source checkout (an unreleased main), read statically

The names are read from magjax's source (``magjax/``, ``scripts/``, ``configs/``, ``tests/``) with Python's ``ast``: every
attribute chain rooted at an imported ``jax`` / ``flax`` / ``optax`` / ``orbax`` module or alias (``jnp.clip``,
``nn.initializers.normal``, ``ocp.args.StandardSave``) and every option name given to ``jax.config.update``.
Each is resolved the way the code reaches it (submodules imported, then attributes), with warnings recorded: a
name that raises is *missing*, one whose access warns (JAX's and NumPy's module ``__getattr__`` deprecations)
is *deprecated*. ``--jax-src`` checks the ``jax.*`` names against a JAX source tree without importing it (a
release not installable here): the module is found by path, the name's first component past it must be defined or
re-exported in that module's source and not be a key of its ``_deprecations`` table; an option of
``jax.config.update`` must be defined in ``jax/_src/config.py``. Run on a new JAX (the GPU host's, a release candidate) it says before any
test runs whether magjax's API surface is still there; ``docs/jax_versions.md`` keeps the table per release.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import pathlib
import re
import sys
import warnings
from dataclasses import dataclass

ROOTS = ("jax", "jaxlib", "flax", "optax", "orbax")
SOURCES = ("magjax", "scripts", "configs", "tests")
REPO = pathlib.Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Use:
    name: str  # dotted, from the package root: "jax.numpy.clip"
    where: str  # the first file using it, relative to the repo


def _dotted(node: ast.AST) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    parts.append(node.id)
    return ".".join(reversed(parts))


def _aliases(tree: ast.Module) -> dict[str, str]:
    """Local name -> the dotted module or object it is bound to, for imports of the audited packages."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in ROOTS:
                    out[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.split(".")[0] in ROOTS:
            for a in node.names:
                out[a.asname or a.name] = f"{node.module}.{a.name}"
    return out


def uses_in(path: pathlib.Path) -> set[str]:
    """The dotted names of the audited packages that one Python file uses."""
    tree = ast.parse(path.read_text(), filename=str(path))
    aliases = _aliases(tree)
    names = set(aliases.values())
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain = _dotted(node)
            if chain is None:
                continue
            head, _, rest = chain.partition(".")
            if head in aliases:
                names.add(f"{aliases[head]}.{rest}")
        if isinstance(node, ast.Call) and _dotted(node.func) in ("jax.config.update",) and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                names.add(f"jax.config:{arg.value}")
    # keep only maximal chains: "jax.random.split" covers "jax.random"
    return {n for n in names if not any(m.startswith(n + ".") for m in names)}


def collect(root: pathlib.Path = REPO) -> list[Use]:
    seen: dict[str, str] = {}
    for src in SOURCES:
        for path in sorted((root / src).rglob("*.py")):
            if "torch_ref" in path.parts:
                continue
            for name in uses_in(path):
                seen.setdefault(name, str(path.relative_to(root)))
    return [Use(n, seen[n]) for n in sorted(seen)]


def resolve(name: str) -> tuple[str, str]:
    """(status, detail): status one of ok / missing / deprecated."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if name.startswith("jax.config:"):
                import jax

                option = name.split(":", 1)[1]
                if option not in jax.config.values:
                    raise KeyError(f"jax.config has no option {option}")
            else:
                parts = name.split(".")
                obj = importlib.import_module(parts[0])
                for i, part in enumerate(parts[1:], start=1):
                    if hasattr(obj, part):
                        obj = getattr(obj, part)
                        continue
                    obj = importlib.import_module(".".join(parts[: i + 1]))
        except Exception as exc:  # noqa: BLE001 - any failure to reach the name is the finding
            return "missing", f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
    dep = [w for w in caught if issubclass(w.category, (DeprecationWarning, FutureWarning))]
    if dep:
        return "deprecated", str(dep[0].message).splitlines()[0][:120]
    return "ok", ""


def _deprecation_keys(text: str) -> set[str]:
    start = text.find("_deprecations = {")
    if start < 0:
        return set()
    end = text.find("\n}", start)
    return set(re.findall(r'^\s+"(\w+)":', text[start:end], flags=re.M))


def resolve_in_source(name: str, src: pathlib.Path) -> tuple[str, str]:
    """(status, detail) for a ``jax.*`` name against the source tree ``src`` (the repo root holding ``jax/``)."""
    if name.startswith("jax.config:"):
        option = name.split(":", 1)[1]
        text = (src / "jax/_src/config.py").read_text()
        return ("ok", "") if re.search(rf"['\"]{option}['\"]", text) else ("missing", "not in jax/_src/config.py")
    parts = name.split(".")
    module = src / parts[0]
    i = 1
    while i < len(parts) and ((module / parts[i]).is_dir() or (module / f"{parts[i]}.py").exists()):
        module = module / parts[i]
        i += 1
    path = module / "__init__.py" if module.is_dir() else module.with_suffix(".py")
    if i == len(parts):
        return ("ok", "") if path.exists() else ("missing", f"no {path.relative_to(src)}")
    text = path.read_text()
    if parts[i] in _deprecation_keys(text):
        return "deprecated", f"in {path.relative_to(src)}'s _deprecations"
    if not re.search(rf"\b{re.escape(parts[i])}\b", text):
        return "missing", f"{parts[i]} not in {path.relative_to(src)}"
    return "ok", ""


def versions() -> str:
    out = []
    for pkg in ("jax", "jaxlib", "flax", "optax", "orbax.checkpoint", "numpy"):
        try:
            out.append(f"{pkg} {importlib.import_module(pkg).__version__}")
        except Exception:  # noqa: BLE001
            out.append(f"{pkg} (not importable)")
    return ", ".join(out) + f", Python {sys.version.split()[0]}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="also write the markdown table here")
    ap.add_argument("--jax-src", type=pathlib.Path, help="check the jax.* names against this JAX source tree instead")
    args = ap.parse_args(argv)
    uses = collect()
    if args.jax_src is not None:
        if not (args.jax_src / "jax/__init__.py").exists():
            print(f"api_audit: {args.jax_src} holds no jax/__init__.py; give the root of a jax-ml/jax checkout", file=sys.stderr)
            return 2
        uses = [u for u in uses if u.name.split(".")[0].split(":")[0] == "jax"]
        rows = [(u, *resolve_in_source(u.name, args.jax_src)) for u in uses]
        against = f"the JAX source at {args.jax_src}"
    else:
        rows = [(u, *resolve(u.name)) for u in uses]
        against = versions()
    bad = [r for r in rows if r[1] != "ok"]
    lines = [f"API audit: {len(rows)} names, {len(bad)} missing or deprecated; {against}", "",
             "| name | first use | status | detail |", "|---|---|---|---|"]
    lines += [f"| `{u.name}` | {u.where} | {s} | {d} |" for u, s, d in sorted(rows, key=lambda r: (r[1] == "ok", r[0].name))]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out:
        pathlib.Path(args.out).write_text(text)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
