"""A wheelhouse for an offline host: the wheels magjax needs that the host lacks, for the host's Python and
platform, in one folder under a size limit; and the matching offline install.

    # on a machine with network: for a Python 3.12 manylinux host with the packages of `pip list` there
    python scripts/wheelhouse.py build wheels/ --python 3.12 --have host-pip-list.txt
    # the same, the host's packages named (versions unknown: none of them nor their dependencies is fetched)
    python scripts/wheelhouse.py build wheels/ --python 3.12 --have-names jax,jaxlib,flax,optax,torch
    # on the host, no network: into its environment, or into a folder when site-packages is read-only
    python scripts/wheelhouse.py install wheels/
    python scripts/wheelhouse.py install wheels/ --target /tmp/magjax-deps   # then PYTHONPATH=/tmp/magjax-deps

``build`` makes magjax's own wheel (``pip wheel --no-deps`` of this tree) and walks its requirements (the core
ones and ``--extras``, default ``torch``) breadth-first: a project the host has (``--have``: ``pip list`` or
``pip freeze`` output; ``--have-names``) is skipped with everything below it; every other one is fetched with
``pip download --no-deps --only-binary=:all:`` for the target (``--python``, ``--platform``; imageio-ffmpeg built
from its sdist, without the 65-MB ffmpeg it bundles: ``FROM_SDIST``), and its wheel's
``Requires-Dist`` (markers evaluated for that target) goes on the walk. It ends with the folder's size, and
exits 2 when it is over ``--max-mb`` (default 64: what travels with the source tree to the GPU host) or when a
project has no wheel for the target. ``install`` installs every wheel of the folder with ``--no-index`` and
pip's configuration ignored (``--isolated``): nothing is looked up on a network or another local index.
Without ``--target`` pip installs magjax with its extras against what the environment already has;
with it, every wheel goes into that folder with ``--no-deps``.
"""

from __future__ import annotations

import argparse
import email.parser
import glob
import os
import re
import subprocess
import sys
import tomllib
import zipfile

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# the GPU host's preinstalled packages when no --have is given (its image: JAX 0.11.2 with the CUDA 13 plugin)
DEFAULT_HAVE = ("jax", "jaxlib", "jax-cuda13-plugin", "jax-cuda13-pjrt", "flax", "optax", "orbax-checkpoint", "numpy",
                "scipy", "torch", "transformers", "safetensors", "numba", "matplotlib", "pytest", "pytest-xdist")
PLATFORMS = ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64")
# built here from the project's sdist instead (pure Python, for any target): imageio-ffmpeg's platform wheels carry a
# 65-MB ffmpeg binary; without it imageio-ffmpeg uses an ffmpeg on PATH, and magjax render writes GIFs where there is none
FROM_SDIST = {"imageio-ffmpeg"}


class WheelhouseError(Exception):
    pass


def read_have(text: str) -> set[str]:
    """Project names from ``pip list`` (``name version`` columns, with or without its header), ``pip freeze``
    (``name==version``, ``name @ url``) or one name a line; canonicalised."""
    names = set()
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", "Package ", "-")):
            continue
        names.add(canonicalize_name(re.split(r"[\s=@<>!~;\[]", line, maxsplit=1)[0]))
    return names


def target_environment(python: str, platform_tag: str) -> dict:
    """packaging's marker environment of the target interpreter (CPython on Linux)."""
    env = default_environment()
    machine = "aarch64" if "aarch64" in platform_tag else "x86_64"
    env.update(python_version=python, python_full_version=f"{python}.0", implementation_name="cpython",
               platform_python_implementation="CPython", sys_platform="linux", platform_system="Linux",
               os_name="posix", platform_machine=machine)
    return env


def magjax_requirements(extras: list[str]) -> list[Requirement]:
    """magjax's core requirements and those of ``extras``, from this tree's pyproject.toml."""
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        project = tomllib.load(fh)["project"]
    optional = project.get("optional-dependencies", {})
    unknown = [e for e in extras if e not in optional]
    if unknown:
        raise WheelhouseError(f"unknown extra {unknown[0]!r}: magjax has {', '.join(optional)}")
    return [Requirement(r) for r in project["dependencies"] + [r for e in extras for r in optional[e]]]


def wheel_requirements(path: str, env: dict, extras: set[str]) -> list[Requirement]:
    """The ``Requires-Dist`` of a wheel whose markers hold on ``env`` (with the wanted ``extras``)."""
    with zipfile.ZipFile(path) as zf:
        meta = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        msg = email.parser.Parser().parsestr(zf.read(meta).decode("utf-8"))
    out = []
    for text in msg.get_all("Requires-Dist") or []:
        req = Requirement(text)
        if req.marker is None or any(req.marker.evaluate({**env, "extra": e}) for e in (extras or {""})):
            out.append(req)
    return out


def _wheel_name(path: str) -> str:
    return canonicalize_name(os.path.basename(path).split("-")[0])


def download(reqs: list[Requirement], out: str, python: str, platforms: tuple[str, ...]) -> None:
    """``pip download --no-deps`` of ``reqs`` (one call) for the target; WheelhouseError naming what has no wheel."""
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:", "--python-version", python,
           "--implementation", "cp", "-d", out] + [a for p in platforms for a in ("--platform", p)]
    cmd += [str(Requirement(f"{r.name}{r.specifier}")) for r in reqs]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise WheelhouseError(f"pip download failed for {', '.join(r.name for r in reqs)}: "
                              f"{(proc.stderr.strip().splitlines() or ['?'])[-1]}")


def build_from_sdist(req: Requirement, out: str) -> None:
    """``pip wheel --no-deps --no-binary`` of ``req``: its pure-Python wheel, built here."""
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-binary", req.name, "-w", out,
                           str(Requirement(f"{req.name}{req.specifier}"))], capture_output=True, text=True)
    if proc.returncode:
        raise WheelhouseError(f"building {req.name} from its sdist failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")


def build(out: str, *, python: str, platforms: tuple[str, ...], have: set[str], extras: list[str]) -> dict:
    """Fill ``out``; returns {project: wheel file} and what was skipped."""
    env = target_environment(python, platforms[0])
    level = [r for r in magjax_requirements(extras) if r.marker is None or r.marker.evaluate(env)]
    os.makedirs(out, exist_ok=True)
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", out, ROOT],
                          capture_output=True, text=True)
    if proc.returncode:
        raise WheelhouseError(f"building magjax's wheel failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")
    wanted: dict[str, set[str]] = {}  # project -> extras asked of it
    skipped: set[str] = set()
    while level:
        fetch = []
        for req in level:
            name = canonicalize_name(req.name)
            if name in have or name == "magjax":
                skipped.add(name)
                continue
            if name not in wanted:
                fetch.append(req)
            wanted.setdefault(name, set()).update(req.extras)
        if not fetch:
            break
        binary = [r for r in fetch if canonicalize_name(r.name) not in FROM_SDIST]
        if binary:
            download(binary, out, python, platforms)
        for req in fetch:
            if canonicalize_name(req.name) in FROM_SDIST:
                build_from_sdist(req, out)
        wheels = {_wheel_name(p): p for p in glob.glob(os.path.join(out, "*.whl"))}
        level = []
        for req in fetch:
            name = canonicalize_name(req.name)
            level += wheel_requirements(wheels[name], env, wanted[name])
    wheels = {_wheel_name(p): p for p in glob.glob(os.path.join(out, "*.whl"))}
    return {"wheels": wheels, "skipped": sorted(skipped)}


def folder_mb(out: str) -> float:
    return sum(os.path.getsize(p) for p in glob.glob(os.path.join(out, "*"))) / 2**20


def install(folder: str, *, target: str | None, extras: str) -> int:
    wheels = sorted(glob.glob(os.path.join(folder, "*.whl")))
    if not any(_wheel_name(w) == "magjax" for w in wheels):
        raise WheelhouseError(f"{folder}: no magjax wheel in it; build it with: python scripts/wheelhouse.py build {folder}")
    base = [sys.executable, "-m", "pip", "install", "--isolated", "--no-index", "--find-links", folder]
    cmd = base + (["--no-deps", "--target", target, *wheels] if target else [f"magjax[{extras}]" if extras else "magjax"])
    return subprocess.run(cmd).returncode


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    b = sub.add_parser("build", help="fetch the wheels (needs network)")
    b.add_argument("out", help="the wheelhouse folder")
    b.add_argument("--python", default="3.12", help="the host's Python, major.minor (default 3.12)")
    b.add_argument("--platform", action="append", help=f"pip platform tags, in order (default {', '.join(PLATFORMS)})")
    b.add_argument("--have", help="a file of the host's `pip list` or `pip freeze` output: those projects are not fetched")
    b.add_argument("--have-names", help="comma-separated project names the host has (with --have, added to it)")
    b.add_argument("--extras", default="torch", help="magjax extras to include (default torch: smplx; the host has pytest)")
    b.add_argument("--max-mb", type=float, default=64.0, help="size limit of the folder (default 64)")
    i = sub.add_parser("install", help="install from the wheelhouse, offline")
    i.add_argument("folder")
    i.add_argument("--target", help="install every wheel here (--no-deps) instead of into the environment")
    i.add_argument("--extras", default="torch", help="magjax extras to install (default torch)")
    args = p.parse_args(argv)
    try:
        if args.what == "install":
            return install(args.folder, target=args.target, extras=args.extras)
        have = set()
        if args.have:
            if not os.path.exists(args.have):
                raise WheelhouseError(f"--have {args.have}: file not found (write it on the host with: pip list > FILE)")
            with open(args.have) as fh:
                have |= read_have(fh.read())
        if args.have_names:
            have |= read_have(args.have_names.replace(",", "\n"))
        if not args.have and not args.have_names:
            have = {canonicalize_name(n) for n in DEFAULT_HAVE}
        extras = [e for e in args.extras.split(",") if e]
        got = build(args.out, python=args.python, platforms=tuple(args.platform or PLATFORMS), have=have, extras=extras)
    except WheelhouseError as exc:
        print(f"wheelhouse: error: {exc}", file=sys.stderr)
        return 2
    size = folder_mb(args.out)
    largest = sorted(got["wheels"].values(), key=os.path.getsize, reverse=True)[:5]
    print(f"{args.out}: {len(got['wheels'])} wheels, {size:.1f} MB for Python {args.python} "
          f"({', '.join(args.platform or PLATFORMS)}); the host's, not fetched: {', '.join(got['skipped']) or 'none'}")
    print("largest: " + ", ".join(f"{os.path.basename(w)} {os.path.getsize(w) / 2**20:.1f} MB" for w in largest))
    if size > args.max_mb:
        print(f"wheelhouse: error: {size:.1f} MB is over --max-mb {args.max_mb:g}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
