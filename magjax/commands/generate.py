"""``magjax generate`` (files and folders) and ``magjax stream`` (live audio)."""

from __future__ import annotations

import argparse
import os
import sys

from magjax.commands.args import add_batch_arg, add_sampler_args, positive_int, sampler_config
from magjax.core.conventions import FPS, HINT_JOINS
from magjax.core.errors import MagjaxError
from magjax.core.live import LIVE, LiveConfig


def cmd_generate(args, overrides) -> int:
    """``magjax generate``: motion files from speech files (one or a folder); exit 1 when any file of a batch failed."""
    from magjax.generation.files import generate_files
    from magjax.generation.generator import BATCH_SIZE
    from magjax.generation.hints import HintSpec

    results = generate_files(args.checkpoint, args.audio, args.out, textgrid=args.textgrid, transcript=args.transcript,
                             speaker=args.speaker, seed_motion=args.seed_motion, sampler=sampler_config(args),
                             samples=args.samples, seed=args.seed, hubert_model=args.hubert_model,
                             hubert_backend=args.hubert_backend, batch_size=args.batch_size or BATCH_SIZE,
                             hint=HintSpec(args.hint, args.hint_frames, args.hint_parts, args.regenerate_frames, args.regenerate_parts,
                                           args.hint_join, labels=HINT_FLAGS),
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




#: how the library's hint fields (``HintSpec``) are given on the command line
HINT_FLAGS = (("motion", "--hint"), ("frames", "--hint-frames"), ("parts", "--hint-parts"),
              ("regenerate_frames", "--regenerate-frames"), ("regenerate_parts", "--regenerate-parts"), ("join", "--hint-join"))


def hop_seconds(text) -> float | str:
    """argparse type: seconds > 0, or ``window``."""
    if text == "window":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds > 0 or 'window', got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0 or 'window', got {text!r}")
    return value


def seconds_or(word: str):
    """An argparse type: seconds >= 0, or ``word`` (-> None)."""

    def parse(text) -> float | None:
        if isinstance(text, str) and text == word:
            return None
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected seconds >= 0 or {word!r}, got {text!r}") from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"expected seconds >= 0 or {word!r}, got {text!r}")
        return value

    return parse


right_context, hubert_context = seconds_or("offline"), seconds_or("chunk")


def cmd_stream(args, overrides) -> int:
    """``magjax stream``: live gestures from a wav (paced or as fast as it goes) or stdin, to an npz and optional JSON
    lines."""
    from magjax.generation.stream import stream_to_file

    if args.right_context is None:  # the offline grid, at the window hop (its chunks wait a minute anyway)
        if args.hop not in (None, "window"):
            raise MagjaxError(f"--hop {args.hop:g} needs live feature chunks: give --right-context in seconds (not 'offline'), "
                              "or drop --hop")
        live = None
    else:
        hop = LIVE.hop if args.hop is None else None if args.hop == "window" else args.hop
        live = LiveConfig(args.right_context, hop, args.hubert_context)
    report = stream_to_file(args.checkpoint, args.audio, args.out, speaker=args.speaker, sampler=sampler_config(args),
                            seed=args.seed, live=live, realtime=args.realtime, rate=args.rate, block_ms=args.block_ms,
                            jsonl=args.jsonl, hubert_model=args.hubert_model)
    say = sys.stderr if args.jsonl == "-" else sys.stdout  # stdout carries the frames then
    rc = "offline feature grid" if args.right_context is None else f"right context {args.right_context:g} s"
    rc += f", hop {report.hop_seconds:g} s"
    print(f"{args.out}: {report.frames} frames for {report.audio_seconds:.1f} s of audio ({rc}); latency p50 "
          f"{report.latency_p50:.2f} s, p95 {report.latency_p95:.2f} s, max {report.latency_max:.2f} s (algorithmic: "
          f"{report.algorithmic_mean:.2f} s mean, {report.algorithmic_max:.2f} s max)"
          + (f"; kept up: {'yes' if report.kept_up else 'no'} (max lag {report.max_lag_s:.2f} s)" if report.realtime else ""),
          file=say)
    if report.error:
        raise MagjaxError(report.error + (f" ({report.frames} frames written to {args.out})" if report.frames else ""))
    return 0


def register(sub) -> None:
    """Add the ``generate and stream`` subcommands and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("generate", help="speech audio -> a BEAT2-format SMPL-X motion npz (stage 2 checkpoint)",
                       description="Generate gestures for a wav of any rate and channel count, long files window by window "
                       "(64 frames, 4 carried over). Text is optional (--textgrid or --transcript); without it the text branch sees PAD.")
    p.add_argument("--checkpoint", required=True, help="stage-2 workdir (magjax train mmag)")
    p.add_argument("--audio", required=True, help="speech audio file, or a folder of them (batch: OUT is then a folder; "
                   "a bad file gets an error line and the batch goes on; exit 1 if any failed)")
    p.add_argument("--textgrid", help="word alignment (Praat TextGrid, e.g. from the Montreal Forced Aligner); for a folder of "
                   "audio, a folder of <name>.TextGrid")
    p.add_argument("--transcript", help="the spoken text (or @FILE) when there is no TextGrid; words are spread over the "
                   "voiced stretches of the audio by length (approximate timing; see magjax/readers/transcript.py)")
    p.add_argument("--speaker", help="speaker id or name (default: the first of the training speaker set)")
    p.add_argument("--hubert-model", help="HuBERT directory when it moved since magjax prepare (the same weights; checked by hash)")
    p.add_argument("--hubert-backend", choices=("flax", "torch"), default="flax",
                   help="HuBERT with magjax's Flax port (default; no torch needed) or transformers' torch model")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (sample k uses seed + k)")
    p.add_argument("--seed-motion", help="BEAT2 npz to continue from: its last 4 frames seed the first window (default rest pose)")
    p.add_argument("--samples", type=int, default=1, help="how many samples (written as OUT_k.npz)")
    g = p.add_argument_group("gesture hints and editing", "keep part of a motion and generate the rest in sync with the audio "
                             "(one audio file; the motion must have its frames: floor(seconds x 30)). Frames are 30-fps motion "
                             "frames, A:B half-open (B not included; A: runs to the end), comma-separated. Parts: the run's (upper, hands, "
                             "lower unless "
                             "stage 1 split the body otherwise: configs/mtavae_beat2.py parts=).")
    g.add_argument("--hint", metavar="MOTION.npz", help="a BEAT2 npz of the audio's length to keep from (alone: all of it)")
    g.add_argument("--hint-frames", metavar="A:B,...", help="keep these frames (every part, or the --hint-parts)")
    g.add_argument("--hint-parts", metavar="P,...", help="keep these parts (on every frame, or on the --hint-frames)")
    g.add_argument("--regenerate-frames", metavar="A:B,...", help="redo these frames, keep the rest of --hint")
    g.add_argument("--regenerate-parts", metavar="P,...", help="redo these parts, keep the rest of --hint")
    g.add_argument("--hint-join", choices=HINT_JOINS, help="how kept and generated frames meet. offset (default): kept frames "
                   "are the hint's exactly, and the generated frames next to them carry the difference to the nearest kept pose "
                   "and velocity, eased out over half a second; blend: the generated frames as decoded, and the kept frames "
                   "within half a second of them eased toward the generated motion the same way; cut: no correction (the seam "
                   "as the sampler makes it); decode: the model's decode everywhere, kept frames included. Only the kept "
                   "frames are read: what a regenerated frame or part held never reaches the output")
    add_batch_arg(p)
    add_sampler_args(p)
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
    p.add_argument("--rate", type=positive_int, default=16000, help="sample rate of the PCM on stdin (default 16000)")
    p.add_argument("--speaker", help="speaker id or name (default: the first of the training speaker set)")
    p.add_argument("--right-context", type=right_context, default=LIVE.right_context, metavar="S",
                   help=f"seconds of audio after a chunk its features wait for (default {LIVE.right_context}); "
                   "'offline' = the offline feature grid: the motion of magjax generate, a minute of latency")
    p.add_argument("--hop", type=hop_seconds, metavar="S",
                   help=f"seconds between windows, rounded to 30-fps frames (default {LIVE.hop}; with "
                   "--right-context offline the window hop): each window samples only its last S seconds, the rest of it "
                   "known from the window before, so a frame is out about S after its audio (plus the right context, the "
                   "decoders' look-ahead, none for a causal stage 1, and compute). 'window' = the window hop (64 frames, 4 "
                   "carried over), as magjax generate")
    p.add_argument("--realtime", action="store_true", help="the audio is speech happening now: a file is paced at speaking "
                   "speed, stdin taken as live (paced by its writer); latencies count from when each frame was spoken, "
                   "and the summary says whether compute kept up")
    p.add_argument("--block-ms", type=float, default=20.0, help="audio block per push in milliseconds (default 20)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--hubert-model", help="HuBERT directory when it moved since magjax prepare")
    p.add_argument("--hubert-context", type=hubert_context, default=LIVE.hubert_context, metavar="S",
                   help=f"a run with HuBERT: seconds of HuBERT frames before a live chunk that its transformer pass sees "
                   f"(default {LIVE.hubert_context:g}); the front-end runs once per audio sample. 'chunk' = each chunk's "
                   "own forward over its audio and the 2 s before it")
    add_sampler_args(p)
    p.add_argument("--jsonl", metavar="PATH", help="also write each final frame as a JSON line here (- = stdout; the "
                   "summary then goes to stderr)")
    p.add_argument("--out", required=True, help="output .npz of every final frame (BEAT2 keys), written at the end")
    p.set_defaults(func=cmd_stream)
