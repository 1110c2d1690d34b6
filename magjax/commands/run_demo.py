"""``magjax demo``: the whole pipeline on the built-in synthetic corpus."""

from __future__ import annotations


def cmd_demo(args, overrides) -> int:
    """``magjax demo``: the whole pipeline on the synthetic corpus (``--quick``: tiny sizes)."""
    from magjax.commands.demo import run_demo

    run_demo(args.out, quick=args.quick)
    return 0


def register(sub) -> None:
    """Add the ``demo`` subcommand and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("demo", help="run the whole pipeline on the built-in synthetic corpus",
                       description="Make the synthetic corpus and run every stage magjax has on it, printing where each result is.")
    p.add_argument("--out", default="demo_out", help="output directory (reused when run again)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (what the test suite runs)")
    p.set_defaults(func=cmd_demo)
