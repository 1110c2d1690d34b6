"""The ``magjax`` command line: argument parsing over library calls, and what they return printed.
``magjax <command> --help`` explains each command. The library is imported per command, so ``--help``
and the light commands start without JAX's import time."""

from __future__ import annotations

import argparse
import logging
import sys

from magjax.commands import data, evaluate, generate, output, run_demo, tools, train, web
from magjax.core.errors import InputError, MagjaxError

log = logging.getLogger("magjax")

#: the command groups, in the order ``magjax --help`` lists them; each registers its sub-parsers beside its handlers
COMMANDS = (run_demo, data, train, generate, evaluate, output, web, tools)


def _split_overrides(argv):
    """Pull ``--config.a.b=v`` items out of argv (argparse cannot declare them)."""
    overrides = [a for a in argv if a.startswith("--config.")]
    return [a for a in argv if not a.startswith("--config.")], overrides


def build_parser() -> argparse.ArgumentParser:
    """The ``magjax`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="magjax",
        description="MAG co-speech gesture generation in JAX: data, training, generation, evaluation.",
        epilog="Config overrides: append --config.KEY=VALUE (e.g. --config.speakers=2) to commands with --config.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress and conversions")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not read or write the persistent compilation cache (default: on, in $MAGJAX_COMPILE_CACHE "
                        "or ~/.cache/magjax/xla; MAGJAX_COMPILE_CACHE=off also turns it off)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    for group in COMMANDS:
        group.register(sub)
    return parser


def flags_of(parser: argparse.ArgumentParser, argv: list[str]) -> dict[str, str]:
    """``{dest: "--flag"}`` of the command ``argv`` runs (its sub-commands followed): how an ``InputError``'s
    parameters are named to a user of the command line."""
    out = {}
    while parser is not None:
        out.update({a.dest: max(a.option_strings, key=len) for a in parser._actions if a.option_strings})
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        parser = next((subs[0].choices[t] for t in argv if subs and t in subs[0].choices), None)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run ``magjax ARGV``: the exit status (0 ok, 2 for any bad input, with one ``magjax: error:`` line; ``--debug``
    raises instead)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, overrides = _split_overrides(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    if overrides and not hasattr(args, "config"):
        parser.error(f"{args.command} takes no --config overrides (got {overrides[0]})")
    if not args.no_compile_cache:
        from magjax.core.compile_cache import enable

        enable()
    try:
        return args.func(args, overrides)
    except MagjaxError as exc:
        if args.debug:
            raise
        print(f"magjax: error: {exc.labelled(flags_of(parser, argv)) if isinstance(exc, InputError) else exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("magjax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
