"""``magjax make-data``, ``magjax prepare``, ``magjax info``: corpora and the feature cache."""

from __future__ import annotations

import argparse  # noqa: F401
import time

from magjax.commands.args import add_config_args, print_table


def cmd_make_data_synthetic(args, overrides) -> int:
    """``magjax make-data synthetic``: write the synthetic BEAT2-format corpus and say where."""
    from magjax.core.config import load_config, to_dataclass
    from magjax.readers.configs import SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus

    flags = [f"--config.{k}={getattr(args, k)}" for k in ("seed", "speakers", "minutes") if getattr(args, k) is not None]
    cfg = load_config(args.config, [*overrides, *flags], command="make-data synthetic")
    t0 = time.perf_counter()
    info = make_synthetic_corpus(args.out, to_dataclass(SyntheticConfig, cfg))
    print(f"wrote a synthetic BEAT2-format corpus (not BEAT2) to {info['root']}: {info['sequences']} sequences, "
          f"{info['seconds'] / 60:.1f} min, speakers {', '.join(info['speakers'])} in {time.perf_counter() - t0:.1f} s")
    return 0


def cmd_make_data_show(args, overrides) -> int:
    """``magjax make-data show``: convert SHOW clips to a BEAT2-format corpus."""
    from magjax.readers.show import convert_show

    info = convert_show(args.src, args.out, trust_pickle=args.trust_pickle, smplx_model=args.smplx_model,
                        wav_src=args.wav_src, split_json=args.split_json, seed=args.seed)
    print(f"converted {info['sequences']} SHOW clips ({info['minutes']:.1f} min) of {', '.join(info['speakers'])} "
          f"to {args.out}; skipped {info['skipped']} (shorter than 3 s or outside the split)")
    return 0


def cmd_prepare(args, overrides) -> int:
    """``magjax prepare``: the feature cache of a corpus (features, windows, splits)."""
    from magjax.core.config import load_config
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


def cmd_info(args, overrides) -> int:
    """``magjax info``: describe a corpus root (speakers, splits, sequences) or one motion file."""
    from magjax.core.config import load_config, to_dataclass
    from magjax.readers.beat2 import Beat2Corpus
    from magjax.readers.configs import Beat2DataConfig

    if args.root and args.root.lower().endswith(".npz"):
        return _motion_info(args.root)
    cfg = load_config(args.config, overrides, command="info")
    if args.root:
        cfg.root = args.root
    dcfg = to_dataclass(Beat2DataConfig, cfg)
    corpus = Beat2Corpus.from_config(dcfg)
    rows = corpus.summary(split=args.split, speakers=dcfg.speakers or None)
    print(f"{corpus.root}: {len(corpus)} sequences listed in the split file")
    print_table(rows)
    return 0


def _motion_info(path: str) -> int:
    """``magjax info take.npz``: what one motion file holds and what takes it."""
    from magjax.readers.beat2 import describe_motion

    d = describe_motion(path)
    print(f"{d['path']}: a BEAT2-format SMPL-X motion, {d['frames']} frames at {d['fps']} fps ({d['seconds']:.1f} s"
          + (f"; {d['frames_30']} frames at 30 fps as magjax reads it)" if d["fps"] != 30 else ")"))
    print("  arrays: " + ", ".join(f"{k} {v}" for k, v in d["arrays"].items()))
    print(f"  moving: {', '.join(d['moving']) or 'nothing (a still pose)'}; face: {'yes' if d['face'] else 'no (zero expressions)'}; "
          f"translation: {'yes' if d['travels'] else 'none'}")
    if d["model"] or d["gender"]:
        print(f"  model: {d['model'] or '?'}, gender: {d['gender'] or '?'}")
    print(f"  use it: magjax view {path} | magjax render {path} --out take.mp4 | magjax export {path} --format glb "
          f"--out take.glb | magjax generate ... --hint {path} (or --seed-motion)")
    return 0


def register(sub) -> None:
    """Add the ``make-data, prepare and info`` subcommands and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("make-data", help="write a BEAT2-format corpus (synthetic, or converted SHOW)")
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    s = kinds.add_parser("synthetic", help="the built-in synthetic BEAT2-format corpus (not BEAT2)",
                         description="Write a synthetic BEAT2-format corpus: speech-like audio, TextGrids and SMPL-X motion that follows "
                                     "the audio.")
    s.add_argument("--out", required=True, help="root directory to write")
    add_config_args(s, "make-data synthetic")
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
    add_config_args(p, "prepare")
    p.add_argument("--features", action="append",
                   help="extra feature groups, comma separated: motion mfcc onset_amp hubert word_ids clap face "
                   "(face: the jaw and the expression coefficients, for a stage 1 with the face part)")
    p.add_argument("--hubert-model", help="HuBERT checkpoint directory (transformers save_pretrained layout)")
    p.add_argument("--hubert-backend", choices=("flax", "torch"),
                   help="run HuBERT with magjax's Flax port (default; no torch needed) or transformers' torch model")
    p.add_argument("--clap-model", help="CLAP model directory (transformers ClapModel + ClapProcessor)")
    p.add_argument("--word-vectors", help="fastText .bin or .vec file for the vocabulary")
    p.add_argument("--smplx-model", help="SMPL-X model .npz for forward kinematics (foot contact); default built-in skeleton")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("info", help="read a BEAT2-format corpus, or one motion file, and print what is in it",
                       description="Read every selected sequence (checking each file) and print sequences, minutes and words per "
                       "split and speaker; given one motion .npz, print its frames, frame rate, arrays, what moves, and the "
                       "commands that take it.")
    p.add_argument("root", nargs="?", help="data root (overrides the config's root), or one BEAT2-format motion .npz")
    add_config_args(p, "info", "synthetic")
    p.add_argument("--split", choices=("train", "val", "test", "additional"), help="only this split")
    p.set_defaults(func=cmd_info)
