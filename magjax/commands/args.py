"""Arguments several commands share (config, sampler, batch, training run), and their parsing."""

from __future__ import annotations

import argparse

from magjax.core.config import COMMAND_CONFIGS
from magjax.core.errors import MagjaxError


def add_config_args(p: argparse.ArgumentParser, command: str, variant: str = "") -> None:
    """Add ``--config FILE[:VARIANT]`` defaulting to ``command``'s shipped config (with ``variant``)."""
    default = COMMAND_CONFIGS[command][0] + (f":{variant}" if variant else "")
    p.add_argument("--config", default=default, help=f"config file[:variant] (default: {default})")


def add_sampler_args(p: argparse.ArgumentParser, preset: str = "mar") -> None:
    """``--preset`` and one flag per ``SamplerConfig`` field that has one (its ``_flag`` metadata)."""
    import dataclasses

    from magjax.generation.sampling import PRESETS, SamplerConfig

    names = ", ".join(f"{k} ({v.describe()})" for k, v in PRESETS.items())
    p.add_argument("--preset", choices=tuple(PRESETS), default=preset,
                   help=f"named sampler settings, the flags below override its fields: {names} (default: {preset})")
    for f in dataclasses.fields(SamplerConfig):
        if "flag" in f.metadata:
            m = f.metadata
            p.add_argument(m["flag"], dest=f.name, type=positive_int if m["minimum"] == 1 else m["type"], choices=m["choices"],
                           help=m["help"])


def add_batch_arg(p: argparse.ArgumentParser) -> None:
    """Add ``--batch-size`` (sequences per sampler call)."""
    p.add_argument("--batch-size", type=positive_int,
                   help="sequences (files and their samples) sharing each sampler call, windows in lockstep; each motion is "
                   "what it gets alone (default magjax.generation.generator.BATCH_SIZE = 16, the best throughput measured "
                   "on 2 CPU cores: BENCHMARKS.md)")


def positive_int(text: str) -> int:
    """argparse type: an int >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def sampler_config(args):
    """The ``SamplerConfig`` of ``--preset`` with every sampler flag given on the command line in its place."""
    import dataclasses

    from magjax.generation.sampling import PRESETS, SamplerConfig

    given = {}
    for f in dataclasses.fields(SamplerConfig):
        value = getattr(args, f.name, None) if "flag" in f.metadata else None
        if value is not None:
            given[f.name] = str(value) if f.type == "str" else value  # --steps 25 is the respacing "25"
    return dataclasses.replace(PRESETS[args.preset], **given)


def add_run_args(p: argparse.ArgumentParser) -> None:
    """What every training command takes besides its data and config."""
    p.add_argument("--resume", help="continue another run's checkpoint (state and data position)")
    p.add_argument("--init-from", help="start from another run's params (fresh optimiser)")
    p.add_argument("--devices", type=int, help="use the first N devices (default all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard events to WORKDIR/tensorboard (tb extra)")
    p.add_argument("--profile", type=step_range, metavar="STEP_A:STEP_B",
                   help="write a jax.profiler trace of steps STEP_A+1..STEP_B to WORKDIR/profile (TensorBoard or Perfetto)")
    p.add_argument("--log-compiles", action="store_true", help="log every XLA compilation (jax_log_compiles)")
    d = p.add_argument_group("multi-host (one process per host; every process runs the same command)")
    d.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0 (jax.distributed)")
    d.add_argument("--num-processes", type=positive_int, help="processes in the run (with --coordinator)")
    d.add_argument("--process-id", type=int, help="this process's index, 0..N-1 (with --coordinator)")
    d.add_argument("--distributed", action="store_true",
                   help="jax.distributed with the platform's auto-detection (Cloud TPU pods, SLURM, Open MPI)")


def step_range(text: str) -> tuple[int, int]:
    """argparse type: ``A:B`` with 0 <= A < B -> (A, B)."""
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected STEP_A:STEP_B (e.g. 10:15), got {text!r}") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"expected 0 <= STEP_A < STEP_B, got {text!r}")
    return a, b


def start_distributed(args) -> None:
    """``jax.distributed`` from the multi-host flags, before any other JAX call."""
    explicit = [args.coordinator, args.num_processes, args.process_id]
    if any(v is not None for v in explicit):
        if any(v is None for v in explicit):
            raise MagjaxError("multi-host runs need all of --coordinator HOST:PORT, --num-processes N and --process-id I "
                              "(or --distributed for the platform's auto-detection)")
        if not 0 <= args.process_id < args.num_processes:
            raise MagjaxError(f"--process-id {args.process_id} is outside 0..{args.num_processes - 1}")
        from magjax.train.sharding import initialize_distributed

        initialize_distributed(args.coordinator, args.num_processes, args.process_id)
    elif args.distributed:
        import jax

        jax.distributed.initialize()


def print_table(rows: list[dict]) -> None:
    """Print dict rows as aligned columns (floats to 2 decimals)."""
    if not rows:
        print("(no sequences)")
        return
    cols = list(rows[0])
    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)
    widths = [max(len(c), *(len(fmt(r[c])) for r in rows)) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for r in rows:
        print("  ".join(fmt(r[c]).ljust(w) for c, w in zip(cols, widths, strict=True)))
