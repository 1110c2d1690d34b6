"""What the benchmarks measure on: a synthetic speech recording (``speech_wav``), a generator with random
weights at a named size (``bench_generator``), a stream's timing from the flags (``live_config``) and the trained
stage-2 run a quality benchmark scores (``add_run_args``, ``resolve_run``: ``--demo DIR`` or ``--run``, ``--cache``
and ``--evaluator``)."""

from __future__ import annotations

import argparse
import os

TINY_BATCH = 8  # the tiny models' train batch (--quick, and the parallel section, always tiny): the sections share one MMAG step


def speech_wav(tmp: str, seconds: float):
    """A synthetic speech recording of ``seconds`` (the synthetic corpus's audio: phrases, accents, pauses)."""
    import soundfile

    from magjax.readers.configs import SyntheticConfig
    from magjax.readers.synthetic import make_synthetic_corpus

    root = os.path.join(tmp, "speech")
    make_synthetic_corpus(root, SyntheticConfig(speakers=1, minutes=3 * seconds / 60, clip_seconds=seconds))
    wav = sorted(os.listdir(os.path.join(root, "wave16k")))[0]
    return soundfile.read(os.path.join(root, "wave16k", wav), dtype="float32")[0]


def bench_generator(size: str, tmp: str, face: bool = False, process: str = "ddpm", causal: bool = False):
    """(GestureModel, params, Generator, label) of the ``size`` configs (``face``: their ``face`` variants, four
    parts; ``process``: the per-token head's, ddpm, flow or meanflow; ``causal``: stage 1's causal decoders) with
    random weights and a random HuBERT."""
    from magjax.features.hubert import HubertFeatures
    from magjax.features.text import Vocabulary
    from magjax.generation.generator import Generator
    from magjax.testing.random_models import make_random_hubert
    from scripts.bench import models as bench_models

    vtask, vparams, _ = bench_models.stage1(size, face=face, causal=causal)
    task, params, _ = bench_models.stage2(size, vtask, vparams, process=process)
    hubert = HubertFeatures(str(make_random_hubert(os.path.join(tmp, "hubert"), size="base" if size == "paper" else "tiny")))
    gen = Generator(task.gesture_model(params, vocab=Vocabulary.build([])), hubert)
    return gen.model, params, gen, f"{size} config ({bench_models.param_count(params) / 1e6:.1f} M params)"


def live_config(right_context: float | None, hop: float | None = None, hubert_context="default"):
    """A stream's ``live=``: None (the offline grid) when ``right_context`` is None, else a ``LiveConfig`` (``hop``
    None: the window hop; ``hubert_context`` None: each chunk's own forward; default ``LIVE``'s)."""
    from magjax.core.live import LIVE, LiveConfig

    if right_context is None:
        return None
    return LiveConfig(right_context, hop, LIVE.hubert_context if hubert_context == "default" else hubert_context)


def add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--demo", help="a `magjax demo` output folder (made here when it has no stage-2 run)")
    p.add_argument("--run", help="instead of --demo's: a stage-2 workdir (with --cache and --evaluator)")
    p.add_argument("--cache", help="the run's feature cache (its test split is scored)")
    p.add_argument("--evaluator", help="a magjax train evaluator workdir")


def resolve_run(p: argparse.ArgumentParser, args, missing: str) -> tuple[str, str, str]:
    """(stage-2 workdir, feature cache, evaluator workdir); ``missing``: the usage error when neither is given."""
    if args.demo:
        if not os.path.isdir(os.path.join(args.demo, "runs", "mmag", "checkpoints")):
            from magjax.commands.demo import run_demo

            run_demo(args.demo, quick=args.quick)
        return tuple(os.path.join(args.demo, *parts) for parts in (("runs", "mmag"), ("cache",), ("runs", "fgd_evaluator")))
    if args.run and args.cache and args.evaluator:
        return args.run, args.cache, args.evaluator
    p.error(missing)
