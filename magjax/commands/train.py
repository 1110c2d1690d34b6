"""``magjax train vae|mmag|evaluator``."""

from __future__ import annotations

import time

from magjax.commands.args import add_config_args, add_run_args, start_distributed

TRAIN_METRIC = {"vae": ("loss", "loss"), "mmag": ("loss", "diffusion loss"), "evaluator": ("rec_l1", "reconstruction L1")}


def cmd_train(args, overrides) -> int:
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


def register(sub) -> None:
    p = sub.add_parser("train", help="train a stage: vae (MTA-VAE and Table 3 variants), mmag (stage 2), evaluator (FGD network)")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)
    t = stages.add_parser("vae", help="stage 1: the per-part motion VAEs (MTA-VAE, MA/MT-VAE, VAE, VQ-VAE)",
                          description="Train the three part VAEs on a feature cache. Checkpoints and metrics.jsonl go to "
                          "--workdir; re-running continues from the workdir's last checkpoint.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare")
    t.add_argument("--workdir", required=True, help="run directory (checkpoints/, metrics.jsonl)")
    add_config_args(t, "train vae")
    add_run_args(t)
    t.set_defaults(func=cmd_train)

    t = stages.add_parser("evaluator", help="the FGD feature extractor (EMAGE's AESKConv architecture) on this dataset",
                          description="Train magjax's own FGD evaluator, EMAGE's skeleton-aware conv autoencoder (330 rot6d -> "
                          "240 features per 16 frames), on the cache's motion windows. For literature-comparable BEAT2 FGD "
                          "use EMAGE's released AESKConv_240_100.bin with magjax evaluate --evaluator instead.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare")
    t.add_argument("--workdir", required=True, help="run directory (checkpoints/, metrics.jsonl)")
    add_config_args(t, "train evaluator")
    add_run_args(t)
    t.set_defaults(func=cmd_train)

    t = stages.add_parser("mmag", help="stage 2: the fusion block, masked AR transformer and diffusion head (MMAG)",
                          description="Train MMAG on a feature cache over a frozen stage-1 run (--vae). Checkpoints and "
                          "metrics.jsonl go to --workdir; re-running continues from its last checkpoint.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare (mfcc, onset_amp, word_ids[, hubert])")
    t.add_argument("--vae", required=True, help="stage-1 workdir (magjax train vae)")
    t.add_argument("--workdir", required=True, help="run directory")
    add_config_args(t, "train mmag")
    add_run_args(t)
    t.set_defaults(func=cmd_train)
