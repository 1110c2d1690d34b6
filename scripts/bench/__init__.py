"""The benchmarks (``python scripts/bench SECTION ...``: ``__main__``) and what every benchmark script shares:
``median_time``, the run's ``meta`` (commit, machine, versions), ``write_json`` (the ``--json`` tail of
every script), ``live_config`` (a stream's timing from the scripts' flags), and the public fixtures ``speech_wav``
and ``bench_generator``. One module per topic: ``data``,
``features``, ``table3``, ``train``, ``generation``, ``sampling``, ``hardware`` (the machine's ceilings).
Results go to BENCHMARKS.md with command, commit and machine; they are never asserted in tests."""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time

TINY_BATCH = 8  # the tiny models' train batch (--quick, and the parallel section, always tiny): the sections share one MMAG step


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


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
    import bench_models

    from magjax.features.hubert import HubertFeatures
    from magjax.features.text import Vocabulary
    from magjax.generation.generator import Generator
    from magjax.testing.random_models import make_random_hubert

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


def meta(**extra) -> dict:
    """The run's commit, machine (architecture, cores, JAX platform), Python and JAX versions, and ``extra``."""
    import jax

    return {"commit": commit(), "machine": f"{platform.machine()}, {os.cpu_count()} cores, {jax.devices()[0].platform}",
            "python": platform.python_version(), "jax": jax.__version__, **extra}


def write_json(path: str | None, result) -> None:
    """``result`` as JSON at ``path`` (the scripts' ``--json``; nothing when None)."""
    if path:
        with open(path, "w") as fh:
            json.dump(result, fh, indent=1)
