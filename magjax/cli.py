"""The ``magjax`` command line: argument parsing over library calls, and what they return printed.
``magjax <command> --help`` explains each command. The library is imported per command, so ``--help``
and the light commands start without JAX's import time."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

from magjax.config import COMMAND_CONFIGS
from magjax.conventions import FPS
from magjax.errors import MagjaxError

log = logging.getLogger("magjax")


def _add_config_args(p: argparse.ArgumentParser, command: str, variant: str = "") -> None:
    default = COMMAND_CONFIGS[command][0] + (f":{variant}" if variant else "")
    p.add_argument("--config", default=default, help=f"config file[:variant] (default: {default})")


def _add_sampler_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--num-iter", type=int, default=16, help="unmasking rounds per window")
    p.add_argument("--steps", type=int, default=50, help="diffusion steps per round (respaced from 1000)")
    p.add_argument("--cfg", type=float, default=1.0, help="classifier-free guidance scale")
    p.add_argument("--temperature", type=float, default=1.0, help="DDPM noise temperature")
    p.add_argument("--method", choices=("ddpm", "ddim"), default="ddpm", help="diffusion sampler (ddim: --steps is the DDIM stride)")
    p.add_argument("--eta", type=float, default=0.0, help="DDIM noise (0 = deterministic)")
    p.add_argument("--clip-x0", type=float, default=5.0, help="clamp the predicted x0 (standardised latents) to +-this; 0 = off")


def _add_batch_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--batch-size", type=_positive_int,
                   help="sequences (files and their samples) sharing each sampler call, windows in lockstep; each motion is "
                   "what it gets alone (default magjax.generation.generator.BATCH_SIZE = 16, the best throughput measured "
                   "on 2 CPU cores: BENCHMARKS.md)")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _sampler_config(args):
    from magjax.generation.sampling import SamplerConfig

    return SamplerConfig(num_iter=args.num_iter, diffusion_steps=str(args.steps), cfg=args.cfg, temperature=args.temperature,
                         method=args.method, eta=args.eta, clip_x0=args.clip_x0)


def _add_run_args(p: argparse.ArgumentParser) -> None:
    """What every training command takes besides its data and config."""
    p.add_argument("--resume", help="continue another run's checkpoint (state and data position)")
    p.add_argument("--init-from", help="start from another run's params (fresh optimiser)")
    p.add_argument("--devices", type=int, help="use the first N devices (default all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--tensorboard", action="store_true", help="also write TensorBoard events to WORKDIR/tensorboard (tb extra)")
    p.add_argument("--profile", type=_step_range, metavar="STEP_A:STEP_B",
                   help="write a jax.profiler trace of steps STEP_A+1..STEP_B to WORKDIR/profile (TensorBoard or Perfetto)")
    p.add_argument("--log-compiles", action="store_true", help="log every XLA compilation (jax_log_compiles)")
    d = p.add_argument_group("multi-host (one process per host; every process runs the same command)")
    d.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0 (jax.distributed)")
    d.add_argument("--num-processes", type=_positive_int, help="processes in the run (with --coordinator)")
    d.add_argument("--process-id", type=int, help="this process's index, 0..N-1 (with --coordinator)")
    d.add_argument("--distributed", action="store_true",
                   help="jax.distributed with the platform's auto-detection (Cloud TPU pods, SLURM, Open MPI)")


def _step_range(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected STEP_A:STEP_B (e.g. 10:15), got {text!r}") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"expected 0 <= STEP_A < STEP_B, got {text!r}")
    return a, b


def _start_distributed(args) -> None:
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


def _split_overrides(argv):
    """Pull ``--config.a.b=v`` items out of argv (argparse cannot declare them)."""
    overrides = [a for a in argv if a.startswith("--config.")]
    return [a for a in argv if not a.startswith("--config.")], overrides


def _print_table(rows: list[dict]) -> None:
    if not rows:
        print("(no sequences)")
        return
    cols = list(rows[0])
    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)
    widths = [max(len(c), *(len(fmt(r[c])) for r in rows)) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
    for r in rows:
        print("  ".join(fmt(r[c]).ljust(w) for c, w in zip(cols, widths)))


# ----------------------------------------------------------------------------------------- make-data
def cmd_make_data_synthetic(args, overrides) -> int:
    from magjax.config import load_config, to_dataclass
    from magjax.data.configs import SyntheticConfig
    from magjax.data.synthetic import make_synthetic_corpus

    flags = [f"--config.{k}={getattr(args, k)}" for k in ("seed", "speakers", "minutes") if getattr(args, k) is not None]
    cfg = load_config(args.config, [*overrides, *flags], command="make-data synthetic")
    t0 = time.perf_counter()
    info = make_synthetic_corpus(args.out, to_dataclass(SyntheticConfig, cfg))
    print(f"wrote a synthetic BEAT2-format corpus (not BEAT2) to {info['root']}: {info['sequences']} sequences, "
          f"{info['seconds'] / 60:.1f} min, speakers {', '.join(info['speakers'])} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_make_data_show(args, overrides) -> int:
    from magjax.data.show import convert_show

    info = convert_show(args.src, args.out, trust_pickle=args.trust_pickle, smplx_model=args.smplx_model,
                        wav_src=args.wav_src, split_json=args.split_json, seed=args.seed)
    print(f"converted {info['sequences']} SHOW clips ({info['minutes']:.1f} min) of {', '.join(info['speakers'])} "
          f"to {args.out}; skipped {info['skipped']} (shorter than 3 s or outside the split)")
    return 0


# ------------------------------------------------------------------------------------------- prepare
def cmd_prepare(args, overrides) -> int:
    from magjax.config import load_config
    from magjax.data.prepare import configure, prepare

    data, prep = configure(load_config(args.config, overrides, command="prepare"), args.data, features=args.features or (),
                           hubert_model=args.hubert_model, hubert_backend=args.hubert_backend, clap_model=args.clap_model,
                           word_vectors=args.word_vectors, smplx_model=args.smplx_model)
    t0 = time.perf_counter()
    manifest = prepare(data, prep, args.out, progress=not args.no_progress)
    print(f"feature cache {args.out} ({time.perf_counter() - t0:.1f} s): "
          + ", ".join(f"{s} {v['sequences']} seq / {v['windows']} windows" for s, v in manifest["splits"].items()))
    print("features: " + ", ".join(f"{k} {v['shape']}" for k, v in manifest["features"].items()))
    return 0


# --------------------------------------------------------------------------------------------- train
TRAIN_METRIC = {"vae": ("loss", "loss"), "mmag": ("loss", "diffusion loss"), "evaluator": ("rec_l1", "reconstruction L1")}


def cmd_train(args, overrides) -> int:
    _start_distributed(args)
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


# ------------------------------------------------------------------------------------------ generate
def cmd_generate(args, overrides) -> int:
    from magjax.generation.files import generate_files
    from magjax.generation.generator import BATCH_SIZE

    results = generate_files(args.checkpoint, args.audio, args.out, textgrid=args.textgrid, transcript=args.transcript,
                             speaker=args.speaker, seed_motion=args.seed_motion, sampler=_sampler_config(args),
                             samples=args.samples, seed=args.seed, hubert_model=args.hubert_model,
                             hubert_backend=args.hubert_backend, batch_size=args.batch_size or BATCH_SIZE,
                             progress=not args.no_progress)
    done, failed = 0, 0
    for r in results:
        if r.error:
            failed += 1
            print(f"magjax: error: {os.path.basename(r.audio)}: {r.error}", file=sys.stderr)
            continue
        done += 1
        print(f"{', '.join(r.outputs)}: {r.frames} frames ({r.frames / FPS:.1f} s) for {r.audio_seconds:.1f} s of audio, "
              f"speaker {r.speaker.id} ({r.speaker.name}), {r.seconds:.1f} s")
    if os.path.isdir(args.audio):
        print(f"{done} of {done + failed} files generated into {args.out}" + (f"; {failed} failed (above)" if failed else ""))
    return 1 if failed else 0


DEFAULT_RIGHT_CONTEXT = 0.25


def _right_context(text) -> float | None:
    if isinstance(text, str) and text == "offline":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0 or 'offline', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0 or 'offline', got {text!r}")
    return value


def cmd_stream(args, overrides) -> int:
    from magjax.generation.stream import stream_to_file

    report = stream_to_file(args.checkpoint, args.audio, args.out, speaker=args.speaker, sampler=_sampler_config(args),
                            seed=args.seed, right_context=args.right_context, realtime=args.realtime, rate=args.rate,
                            block_ms=args.block_ms, jsonl=args.jsonl, hubert_model=args.hubert_model)
    say = sys.stderr if args.jsonl == "-" else sys.stdout  # stdout carries the frames then
    rc = "offline feature grid" if args.right_context is None else f"right context {args.right_context:g} s"
    print(f"{args.out}: {report.frames} frames for {report.audio_seconds:.1f} s of audio ({rc}); latency p50 "
          f"{report.latency_p50:.2f} s, p95 {report.latency_p95:.2f} s, max {report.latency_max:.2f} s (algorithmic: "
          f"{report.algorithmic_mean:.2f} s mean, {report.algorithmic_max:.2f} s max)"
          + (f"; kept up: {'yes' if report.kept_up else 'no'} (max lag {report.max_lag_s:.2f} s)" if report.realtime else ""),
          file=say)
    if report.error:
        raise MagjaxError(report.error + (f" ({report.frames} frames written to {args.out})" if report.frames else ""))
    return 0


# ------------------------------------------------------------------------------------------ evaluate
def cmd_evaluate(args, overrides) -> int:
    from magjax.eval.evaluate import evaluate, format_table, write_report
    from magjax.generation.generator import BATCH_SIZE

    t0 = time.perf_counter()
    report = evaluate(args.checkpoint, args.data, split=args.split, evaluator=args.evaluator, samples=args.samples,
                      sampler=_sampler_config(args), setting_name=args.setting, protocol=args.protocol, bc_audio=args.bc_audio,
                      controls=args.controls, shuffle=args.shuffle, batch_size=args.batch_size or BATCH_SIZE,
                      seed=args.seed, progress=not args.no_progress)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    paths = write_report(report, args.out or os.path.join(args.checkpoint, "evaluation"))
    print(format_table(report))
    print(f"written: {paths['json']}, {paths['md']}, {paths['png']} ({report['seconds']} s)")
    return 0


# ------------------------------------------------------------------------------------ render, export
def cmd_render(args, overrides) -> int:
    from magjax.render import render, still

    if args.still is not None:
        path = still(args.motion, args.out, t=args.still, compare=args.compare, smplx_model=args.smplx_model, size=args.size)
        print(f"{path}: the frame at {args.still:.2f} s")
        return 0
    out = render(args.motion, args.out, audio=args.audio, compare=args.compare, smplx_model=args.smplx_model, size=args.size,
                 max_seconds=args.seconds)
    print(f"{out['path']}: {out['frames']} frames ({out['seconds']:.1f} s){', with audio' if out['audio'] else ''}")
    return 0


def cmd_export(args, overrides) -> int:
    from magjax.export import export_bvh

    out = export_bvh(args.motion, args.out, smplx_model=args.smplx_model, scale=args.scale)
    print(f"{out['path']}: BVH, {out['joints']} joints, {out['frames']} frames at {FPS} fps")
    return 0


# ------------------------------------------------------------------------------------ parity, convert
def cmd_parity(args, overrides) -> int:
    from magjax.torch_ref import parity

    results = parity.run(args.modules.split(",") if args.modules else None, seed=args.seed)
    print(parity.format_results(results))
    if args.json:
        parity.write_json(results, args.json)
    failed = [r.module for r in results if not r.ok]
    print(f"{len(results) - len(failed)} of {len(results)} pass" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


def cmd_convert(args, overrides) -> int:
    from magjax.convert import convert_file

    print(convert_file(args.direction, args.kind, args.src, args.dst))
    return 0


# ---------------------------------------------------------------------------------------------- info
def cmd_info(args, overrides) -> int:
    from magjax.config import load_config, to_dataclass
    from magjax.data.beat2 import Beat2Corpus
    from magjax.data.configs import Beat2DataConfig

    cfg = load_config(args.config, overrides, command="info")
    if args.root:
        cfg.root = args.root
    dcfg = to_dataclass(Beat2DataConfig, cfg)
    corpus = Beat2Corpus.from_config(dcfg)
    rows = corpus.summary(split=args.split, speakers=dcfg.speakers or None)
    print(f"{corpus.root}: {len(corpus)} sequences listed in the split file")
    _print_table(rows)
    return 0


# ---------------------------------------------------------------------------------------------- demo
def cmd_demo(args, overrides) -> int:
    from magjax.demo import run_demo

    run_demo(args.out, quick=args.quick)
    return 0


def build_parser() -> argparse.ArgumentParser:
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

    p = sub.add_parser("demo", help="run the whole pipeline on the built-in synthetic corpus",
                       description="Make the synthetic corpus and run every stage magjax has on it, printing where each result is.")
    p.add_argument("--out", default="demo_out", help="output directory (reused when run again)")
    p.add_argument("--quick", action="store_true", help="tiny sizes (what the test suite runs)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("make-data", help="write a BEAT2-format corpus (synthetic, or converted SHOW)")
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    s = kinds.add_parser("synthetic", help="the built-in synthetic BEAT2-format corpus (not BEAT2)",
                         description="Write a synthetic BEAT2-format corpus: speech-like audio, TextGrids and SMPL-X motion that follows the audio.")
    s.add_argument("--out", required=True, help="root directory to write")
    _add_config_args(s, "make-data synthetic")
    s.add_argument("--seed", type=int, help="random seed (the corpus is a function of it)")
    s.add_argument("--speakers", type=int, help="number of speakers (1-10)")
    s.add_argument("--minutes", type=float, help="minutes of speech per speaker")
    s.set_defaults(func=cmd_make_data_synthetic)
    s = kinds.add_parser("show", help="convert the SHOW (TalkSHOW) release to the BEAT2 layout",
                         description="Convert SHOW's per-clip pickles and wavs to smplxflame_30/wave16k/train_test_split.csv. "
                         "SHOW ships pickles: they are only read with --trust-pickle.")
    s.add_argument("--src", required=True, help="the SHOW root (speaker folders chemistry/, conan/, oliver/, seth/)")
    s.add_argument("--out", required=True, help="BEAT2-format root to write")
    s.add_argument("--trust-pickle", action="store_true", help="allow unpickling SHOW's .pkl files (only for files you trust)")
    s.add_argument("--smplx-model", help="SMPL-X model .npz; needed to expand SHOW's 12 PCA hand coefficients")
    s.add_argument("--wav-src", help="where the wavs were extracted, if not next to the pickles")
    s.add_argument("--split-json", help="TalkSHOW's data_utils/train_val_test.json (default: seeded 80/10/10)")
    s.add_argument("--seed", type=int, default=0, help="seed of the 80/10/10 split")
    s.set_defaults(func=cmd_make_data_show)

    p = sub.add_parser("prepare", help="extract features and windows into a cache for training",
                       description="Extract per-frame motion parts, audio and text features (and optional HuBERT, CLAP and "
                       "fastText) from a BEAT2-format root into a memory-mapped cache. Re-running resumes; adding "
                       "--features extends an existing cache.")
    p.add_argument("--data", required=True, help="BEAT2-format root (e.g. data/synthetic)")
    p.add_argument("--out", required=True, help="cache directory to write or extend")
    _add_config_args(p, "prepare")
    p.add_argument("--features", action="append", help="extra feature groups, comma separated: motion mfcc onset_amp hubert word_ids clap")
    p.add_argument("--hubert-model", help="HuBERT checkpoint directory (transformers save_pretrained layout)")
    p.add_argument("--hubert-backend", choices=("flax", "torch"),
                   help="run HuBERT with magjax's Flax port (default; no torch needed) or transformers' torch model")
    p.add_argument("--clap-model", help="CLAP model directory (transformers ClapModel + ClapProcessor)")
    p.add_argument("--word-vectors", help="fastText .bin or .vec file for the vocabulary")
    p.add_argument("--smplx-model", help="SMPL-X model .npz for forward kinematics (foot contact); default built-in skeleton")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("train", help="train a stage: vae (MTA-VAE and Table 3 variants), mmag (stage 2), evaluator (FGD network)")
    stages = p.add_subparsers(dest="stage", metavar="STAGE", required=True)
    t = stages.add_parser("vae", help="stage 1: the per-part motion VAEs (MTA-VAE, MA/MT-VAE, VAE, VQ-VAE)",
                          description="Train the three part VAEs on a feature cache. Checkpoints and metrics.jsonl go to "
                          "--workdir; re-running continues from the workdir's last checkpoint.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare")
    t.add_argument("--workdir", required=True, help="run directory (checkpoints/, metrics.jsonl)")
    _add_config_args(t, "train vae")
    _add_run_args(t)
    t.set_defaults(func=cmd_train)

    t = stages.add_parser("evaluator", help="the FGD feature extractor (EMAGE's AESKConv architecture) on this dataset",
                          description="Train magjax's own FGD evaluator, EMAGE's skeleton-aware conv autoencoder (330 rot6d -> "
                          "240 features per 16 frames), on the cache's motion windows. For literature-comparable BEAT2 FGD "
                          "use EMAGE's released AESKConv_240_100.bin with magjax evaluate --evaluator instead.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare")
    t.add_argument("--workdir", required=True, help="run directory (checkpoints/, metrics.jsonl)")
    _add_config_args(t, "train evaluator")
    _add_run_args(t)
    t.set_defaults(func=cmd_train)

    t = stages.add_parser("mmag", help="stage 2: the fusion block, masked AR transformer and diffusion head (MMAG)",
                          description="Train MMAG on a feature cache over a frozen stage-1 run (--vae). Checkpoints and "
                          "metrics.jsonl go to --workdir; re-running continues from its last checkpoint.")
    t.add_argument("--data", required=True, help="feature cache from magjax prepare (mfcc, onset_amp, word_ids[, hubert])")
    t.add_argument("--vae", required=True, help="stage-1 workdir (magjax train vae)")
    t.add_argument("--workdir", required=True, help="run directory")
    _add_config_args(t, "train mmag")
    _add_run_args(t)
    t.set_defaults(func=cmd_train)

    p = sub.add_parser("generate", help="speech audio -> a BEAT2-format SMPL-X motion npz (stage 2 checkpoint)",
                       description="Generate gestures for a wav of any rate and channel count, long files window by window "
                       "(64 frames, 4 carried over). Text is optional (--textgrid or --transcript); without it the text branch sees PAD.")
    p.add_argument("--checkpoint", required=True, help="stage-2 workdir (magjax train mmag)")
    p.add_argument("--audio", required=True, help="speech audio file, or a folder of them (batch: OUT is then a folder; "
                   "a bad file gets an error line and the batch goes on; exit 1 if any failed)")
    p.add_argument("--textgrid", help="word alignment (Praat TextGrid, e.g. from the Montreal Forced Aligner); for a folder of "
                   "audio, a folder of <name>.TextGrid")
    p.add_argument("--transcript", help="the spoken text (or @FILE) when there is no TextGrid; words are spread over the "
                   "voiced stretches of the audio by length (approximate timing; see magjax/data/transcript.py)")
    p.add_argument("--speaker", help="speaker id or name (default: the first of the training speaker set)")
    p.add_argument("--hubert-model", help="HuBERT directory when it moved since magjax prepare (the same weights; checked by hash)")
    p.add_argument("--hubert-backend", choices=("flax", "torch"), default="flax",
                   help="HuBERT with magjax's Flax port (default; no torch needed) or transformers' torch model")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (sample k uses seed + k)")
    p.add_argument("--seed-motion", help="BEAT2 npz to continue from: its last 4 frames seed the first window (default rest pose)")
    p.add_argument("--samples", type=int, default=1, help="how many samples (written as OUT_k.npz)")
    _add_batch_arg(p)
    _add_sampler_args(p)
    p.add_argument("--out", required=True, help="output .npz (BEAT2 keys: poses, trans, betas, expressions, mocap_frame_rate)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("stream", help="live gestures from an audio stream (a file, or 16-bit PCM on stdin)",
                       description="Drive a stage-2 run with streaming audio: each window is generated as soon as its audio and "
                       "the features' right context have arrived, and each frame is written as soon as it is final. "
                       "--audio - reads raw 16-bit little-endian mono PCM from stdin (e.g. ffmpeg -i IN -f s16le -ac 1 "
                       "-ar 16000 - | magjax stream --audio - ...; arecord -f S16_LE -c 1 -r 16000 for a microphone). "
                       "Prints the frame latencies (p50/p95/max) and, with --realtime, whether it kept up.")
    p.add_argument("--checkpoint", required=True, help="stage-2 workdir (magjax train mmag)")
    p.add_argument("--audio", required=True, help="audio file (any rate), or - for raw PCM on stdin")
    p.add_argument("--rate", type=_positive_int, default=16000, help="sample rate of the PCM on stdin (default 16000)")
    p.add_argument("--speaker", help="speaker id or name (default: the first of the training speaker set)")
    p.add_argument("--right-context", type=_right_context, default=DEFAULT_RIGHT_CONTEXT, metavar="S",
                   help=f"seconds of audio after a chunk its features wait for (default {DEFAULT_RIGHT_CONTEXT}); "
                   "'offline' = the offline feature grid: the motion of magjax generate, a minute of latency")
    p.add_argument("--realtime", action="store_true", help="the audio is speech happening now: a file is paced at speaking "
                   "speed, stdin taken as live (paced by its writer); latencies count from when each frame was spoken, "
                   "and the summary says whether compute kept up")
    p.add_argument("--block-ms", type=float, default=20.0, help="audio block per push in milliseconds (default 20)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--hubert-model", help="HuBERT directory when it moved since magjax prepare")
    _add_sampler_args(p)
    p.add_argument("--jsonl", metavar="PATH", help="also write each final frame as a JSON line here (- = stdout; the "
                   "summary then goes to stderr)")
    p.add_argument("--out", required=True, help="output .npz of every final frame (BEAT2 keys), written at the end")
    p.set_defaults(func=cmd_stream)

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
    _add_batch_arg(p)
    _add_sampler_args(p)
    p.add_argument("--out", help="output folder (default CHECKPOINT/evaluation)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("render", help="a skeleton video (front and side views) of a motion npz, with its audio",
                       description="Draw the motion's forward-kinematics skeleton (built-in, or --smplx-model) from the front and "
                       "the side and encode an H.264 mp4 with the audio muxed in (ffmpeg from the imageio-ffmpeg wheel); "
                       "an output ending in .gif (or no ffmpeg) writes an animated GIF without sound.")
    p.add_argument("motion", help="BEAT2-format npz (e.g. from magjax generate)")
    p.add_argument("--audio", help="wav to mux in (cut to the motion's length)")
    p.add_argument("--compare", help="a second npz (e.g. ground truth) drawn side by side")
    p.add_argument("--smplx-model", help="SMPL-X model .npz for the joints (default built-in skeleton)")
    p.add_argument("--size", type=int, default=360, help="pixels per panel (default 360)")
    p.add_argument("--seconds", type=float, help="render only the first N seconds")
    p.add_argument("--still", type=float, metavar="T", help="write only the frame at T seconds as a PNG (--out x.png)")
    p.add_argument("--out", required=True, help="output .mp4 (or .gif)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="export a motion npz for other tools (BVH for Blender)",
                       description="Write the 55-joint SMPL-X skeleton and the motion as BVH (ZXY Euler degrees, Y up, metres x "
                       "--scale). The npz itself already loads in the SMPL-X Blender add-on and PantoMatrix's tools.")
    p.add_argument("motion", help="BEAT2-format npz")
    p.add_argument("--format", choices=("bvh",), default="bvh", help="output format")
    p.add_argument("--smplx-model", help="SMPL-X model .npz for the rest offsets (default built-in skeleton)")
    p.add_argument("--scale", type=float, default=1.0, help="length unit: 1 = metres, 100 = centimetres")
    p.add_argument("--out", required=True, help="output .bvh")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("parity", help="JAX vs the torch reference, every module, one table (needs the torch extra)",
                       description="Build every module small with random weights, convert them to its torch twin, feed both the "
                       "same inputs and injected randomness, and compare in fp32 (1e-5 single modules, 1e-4 composite); "
                       "HuBERT against transformers' HubertModel; three AdamW train steps of MTA-VAE and MMAG in "
                       "magjax's jitted step and in a torch loop. Exit 1 if any fails.")
    p.add_argument("--modules", help="comma separated subset of: vae, diffloss, mmag, fgd, hubert, train (default all)")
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

    p = sub.add_parser("info", help="read a BEAT2-format corpus and print what is in it",
                       description="Read every selected sequence (checking each file) and print sequences, minutes and words per split and speaker.")
    p.add_argument("root", nargs="?", help="data root (overrides the config's root)")
    _add_config_args(p, "info", "synthetic")
    p.add_argument("--split", choices=("train", "val", "test", "additional"), help="only this split")
    p.set_defaults(func=cmd_info)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv, overrides = _split_overrides(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    if overrides and not hasattr(args, "config"):
        parser.error(f"{args.command} takes no --config overrides (got {overrides[0]})")
    if not args.no_compile_cache:
        from magjax.compile_cache import enable

        enable()
    try:
        return args.func(args, overrides)
    except MagjaxError as exc:
        if args.debug:
            raise
        print(f"magjax: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("magjax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
