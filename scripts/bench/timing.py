"""How the benchmarks time, report and take their flags: ``median_time``, the run's ``meta`` (commit, machine,
versions), ``write_json`` (the ``--json`` tail of every topic), ``warm_generate_s`` and ``topic_parser`` (a topic's command line)."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time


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


def warm_generate_s(gen, audio, scfg) -> float:
    """Warm wall seconds of ``gen.generate(audio)`` (speaker 0) with sampler settings ``scfg``, the setting's window
    program compiled first on 3 s of the same speech (the caller compiles the features' shapes for this length
    once per generator: ``gen.features(audio, frames)``)."""
    gen.generate(audio[: 3 * 16000], speaker=0, sampler=scfg)
    t0 = time.perf_counter()
    gen.generate(audio, speaker=0, sampler=scfg)
    return time.perf_counter() - t0


def topic_parser(topic: str, doc: str) -> argparse.ArgumentParser:
    """The command line of ``python -m scripts.bench TOPIC`` (``topic`` empty: the sections), its help ``doc``."""
    return argparse.ArgumentParser(prog=f"python -m scripts.bench {topic}".rstrip(), description=doc,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
