"""``magjax evaluate``: EMAGE's metrics of a checkpoint."""

from __future__ import annotations

import os
import time

from magjax.commands.args import add_batch_arg, add_sampler_args, sampler_config


def cmd_evaluate(args, overrides) -> int:
    """``magjax evaluate``: the metrics table of a checkpoint on a split, written as evaluation.json / .md / .png."""
    from magjax.eval.evaluate import evaluate, format_table, write_report
    from magjax.generation.generator import BATCH_SIZE

    t0 = time.perf_counter()
    report = evaluate(args.checkpoint, args.data, split=args.split, evaluator=args.evaluator, samples=args.samples,
                      sampler=sampler_config(args), setting_name=args.setting, protocol=args.protocol, bc_audio=args.bc_audio,
                      controls=args.controls, shuffle=args.shuffle, batch_size=args.batch_size or BATCH_SIZE,
                      seed=args.seed, progress=not args.no_progress, smplx_model=args.smplx_model)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    paths = write_report(report, args.out or os.path.join(args.checkpoint, "evaluation"))
    print(format_table(report))
    print(f"written: {paths['json']}, {paths['md']}, {paths['png']} ({report['seconds']} s)")
    return 0


def register(sub) -> None:
    """Add the ``evaluate`` subcommand and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("evaluate", help="FGD, BC, Diversity (and Rec) of a checkpoint on the test split; table, JSON, plot",
                       description="Generate (stage 2) or reconstruct (stage 1) every sequence of the split with the long-form "
                       "sampler and compute EMAGE's metrics: FGD with --evaluator, BC, L1 diversity. The defaults reproduce "
                       "EMAGE's original evaluation (the one published BEAT2 tables use): --protocol emage, --setting beat2. "
                       "Prints the table in the paper's layout (FGD and BC x10, stated) and writes evaluation.json/.md/.png.")
    p.add_argument("--checkpoint", required=True, help="workdir of magjax train mmag (or train vae)")
    p.add_argument("--data", required=True, help="the feature cache the run was trained on (its corpus must still be there)")
    p.add_argument("--evaluator", required=True, help="magjax train evaluator workdir, or EMAGE's AESKConv_240_100.bin")
    p.add_argument("--split", default="test", help="split to evaluate (default test)")
    p.add_argument("--samples", type=int, default=1, help="samples per sequence (BC averaged; all samples enter FGD and Diversity)")
    p.add_argument("--setting", choices=("beat2", "beat2-new", "show"), default="beat2",
                   help="metric recipe: beat2 (EMAGE's original code: BC threshold 0.3, onsets up to the motion's end or 2 s before "
                   "the wav's end; default), beat2-new (EMAGE's newer evaluation tools: threshold 0.1, onsets up to T - 2 s, root "
                   "zeroed), show (TalkSHOW: upper body + hands, BC sigma 0.5)")
    p.add_argument("--protocol", choices=("emage", "full"), default="emage",
                   help="stage 2: emage (default; EMAGE's test loop: whole seconds, a multiple of 8 frames, 60 * rounds + 4 "
                   "frames generated and scored, the first window seeded by the ground truth) or full (every frame generated "
                   "from the rest pose and scored)")
    p.add_argument("--bc-audio", choices=("emage", "stored"),
                   help="how BC reads the wav: emage (librosa's 22 050 Hz default and back to 16 kHz, as EMAGE's original "
                   "evaluation; the beat2 and show default) or stored (the 16 kHz samples as they are; the beat2-new default)")
    p.add_argument("--controls", action="store_true", help="add rows: the same model on shuffled audio and words (scored against the true "
                   "audio), mean pose, random training windows (drawn --samples times)")
    p.add_argument("--shuffle", choices=("phrases", "seconds"), default="phrases",
                   help="how --controls shuffles: phrases (cut in the pauses, every phrase moved; default) or 1-s blocks")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (also draws the shuffle and the random windows of --controls)")
    p.add_argument("--smplx-model", help="an SMPL-X model file (SMPLX_NEUTRAL_2020.npz; the torch extra reads it): a model with a "
                   "face is also scored by EMAGE's face vertex MSE and LVD (without it the face's errors are in coefficient space)")
    add_batch_arg(p)
    add_sampler_args(p)
    p.add_argument("--out", help="output folder (default CHECKPOINT/evaluation)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)
