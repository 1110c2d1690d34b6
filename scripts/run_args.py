"""The stage-2 run a quality benchmark scores: ``--demo DIR`` (a ``magjax demo`` folder, made when it has no
run) or ``--run``, ``--cache`` and ``--evaluator`` given one by one."""

from __future__ import annotations

import argparse
import os


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demo", help="a `magjax demo` output folder (made here when it has no stage-2 run)")
    p.add_argument("--run", help="instead of --demo's: a stage-2 workdir (with --cache and --evaluator)")
    p.add_argument("--cache", help="the run's feature cache (its test split is scored)")
    p.add_argument("--evaluator", help="a magjax train evaluator workdir")


def resolve_run(p: argparse.ArgumentParser, args, missing: str) -> tuple[str, str, str]:
    """(stage-2 workdir, feature cache, evaluator workdir); ``missing``: the usage error when neither is given."""
    if args.demo:
        if not os.path.isdir(os.path.join(args.demo, "runs", "mmag", "checkpoints")):
            from magjax.commands.demo import run_demo

            run_demo(args.demo, quick=args.quick)
        return tuple(os.path.join(args.demo, *parts) for parts in (("runs", "mmag"), ("cache",), ("runs", "fgd_evaluator")))
    if args.run and args.cache and args.evaluator:
        return args.run, args.cache, args.evaluator
    p.error(missing)
