"""``magjax parity`` (JAX against the torch twins) and ``magjax convert`` (weights both ways)."""

from __future__ import annotations


def cmd_parity(args, overrides) -> int:
    """``magjax parity``: every module against its torch twin; exit 1 when a row fails."""
    from magjax.torch_ref import parity

    results = parity.run(args.modules.split(",") if args.modules else None, seed=args.seed)
    print(parity.format_results(results))
    if args.json:
        parity.write_json(results, args.json)
    failed = [r.module for r in results if not r.ok]
    print(f"{len(results) - len(failed)} of {len(results)} pass" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def cmd_convert(args, overrides) -> int:
    """``magjax convert``: weights between magjax and torch / upstream files."""
    from magjax.commands.convert import convert_file

    print(convert_file(args.direction, args.kind, args.src, args.dst))
    return 0


#: ``magjax parity``'s modules (``magjax.torch_ref.parity.CHECKS``, named here so that ``--help`` needs no torch)
PARITY_MODULES = ("vae", "diffloss", "mmag", "fgd", "hubert", "sampler", "train")


def register(sub) -> None:
    """Add the ``parity and convert`` subcommands and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("parity", help="JAX vs the torch reference, every module, one table (needs the torch extra)",
                       description="Build every module small with random weights, convert them to its torch twin, feed both the "
                       "same inputs and injected randomness, and compare in fp32 (1e-5 single modules, 1e-4 composite); "
                       "HuBERT against transformers' HubertModel; the whole window sampler against the torch reference's "
                       "MAR loop on identical draws; three AdamW train steps of MTA-VAE and MMAG in magjax's jitted step "
                       "and in a torch loop. Exit 1 if any fails.")
    p.add_argument("--modules", help=f"comma separated subset of: {', '.join(PARITY_MODULES)} (default all)")
    p.add_argument("--seed", type=int, default=0, help="seed of weights and inputs")
    p.add_argument("--json", help="also write the rows as JSON here")
    p.set_defaults(func=cmd_parity)

    p = sub.add_parser("convert", help="weights between torch state_dicts (upstream keys) and magjax's Flax params",
                       description="--from torch: a torch state_dict (.bin/.pt with weights_only loading, .safetensors, or a "
                       "transformers directory for hubert) -> a Flax params .safetensors. --from jax: a Flax params file or "
                       "a magjax training workdir (EMA params) -> a torch state_dict (.bin/.pt/.safetensors) in the upstream "
                       "layout. Kinds: hubert (transformers HubertModel), diffloss (MAR DiffLoss, net.* keys; from an MMAG "
                       "run its head), fgd (EMAGE VAESKConv with masks), vae / mmag / generic (magjax's torch reference "
                       "keys, EMAGE names for the motion networks).")
    p.add_argument("--from", dest="direction", choices=("torch", "jax"), required=True, help="which side IN is")
    p.add_argument("--kind", choices=("hubert", "diffloss", "fgd", "vae", "mmag", "generic"), required=True, help="what the weights are")
    p.add_argument("src", metavar="IN", help="input file or directory")
    p.add_argument("dst", metavar="OUT", help="output file (.safetensors for Flax params; .bin/.pt/.safetensors for torch)")
    p.set_defaults(func=cmd_convert)
