"""``magjax train vae|mmag|evaluator``."""

from __future__ import annotations

import time

from magjax.commands.args import add_config_args, add_run_args, start_distributed

TRAIN_METRIC = {"vae": ("loss", "loss"), "mmag": ("loss", "diffusion loss"), "evaluator": ("rec_l1", "reconstruction L1")}


def cmd_train(args, overrides) -> int:
    """``magjax train STAGE``: train (or resume) a stage into its workdir, on every local device or across hosts."""
    start_distributed(args)
    import jax

    from magjax.train.runs import train_stage

    if args.log_compiles:
        jax.config.update("jax_log_compiles", True)
    t0 = time.perf_counter()
    out = train_stage(args.stage, args.config, args.data, args.workdir, overrides=overrides, vae=getattr(args, "vae", None),
                      resume=args.resume, init_from=args.init_from, devices=args.devices, progress=not args.no_progress,
                      tensorboard=args.tensorboard, profile=args.profile)
    key, label = TRAIN_METRIC[args.stage]
    print(f"{args.workdir}: step {out.step} ({out.source}) in {time.perf_counter() - t0:.1f} s; {label} "
          f"{out.metrics.get(key, float('nan')):.4f}" + ("" if not out.stopped_by else f"; stopped by {out.stopped_by}"))
    return 0


_DATA = ("--data", "feature cache from magjax prepare")
_WORKDIR = ("--workdir", "run directory (checkpoints/, metrics.jsonl)")
#: (stage, help, description, required inputs) of each ``magjax train`` sub-command
STAGES = (
    ("vae", "stage 1: the per-part motion VAEs (MTA-VAE, MA/MT-VAE, VAE, VQ-VAE)",
     "Train the three part VAEs on a feature cache. Checkpoints and metrics.jsonl go to --workdir; re-running continues "
     "from the workdir's last checkpoint.", (_DATA, _WORKDIR)),
    ("evaluator", "the FGD feature extractor (EMAGE's AESKConv architecture) on this dataset",
     "Train magjax's own FGD evaluator, EMAGE's skeleton-aware conv autoencoder (330 rot6d -> 240 features per 16 frames), "
     "on the cache's motion windows. For literature-comparable BEAT2 FGD use EMAGE's released AESKConv_240_100.bin with "
     "magjax evaluate --evaluator instead.", (_DATA, _WORKDIR)),
    ("mmag", "stage 2: the fusion block, masked AR transformer and diffusion head (MMAG)",
     "Train MMAG on a feature cache over a frozen stage-1 run (--vae). Checkpoints and metrics.jsonl go to --workdir; "
     "re-running continues from its last checkpoint.",
     (("--data", "feature cache from magjax prepare (mfcc, onset_amp, word_ids[, hubert])"),
      ("--vae", "stage-1 workdir (magjax train vae)"), ("--workdir", "run directory"))),
)


def register(sub) -> None:
    """Add the ``train`` subcommand and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("train", help="train a stage: vae (MTA-VAE and Table 3 variants), mmag (stage 2), evaluator (FGD network)")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)
    for stage, help_, description, inputs in STAGES:
        t = stages.add_parser(stage, help=help_, description=description)
        for flag, text in inputs:
            t.add_argument(flag, required=True, help=text)
        add_config_args(t, f"train {stage}")
        add_run_args(t)
        t.set_defaults(func=cmd_train)
