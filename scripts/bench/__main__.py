"""magjax's benchmarks, from the repository root (results go to BENCHMARKS.md with command, commit and machine).

    python -m scripts.bench SECTION [SECTION ...] [--quick] [--json F]    # throughput sections, one process
    python -m scripts.bench TOPIC [flags]                                 # one topic; TOPIC --help for its flags

Sections (several at once): data, features, table3, scaling, compile_cache, sampling, batch, train,
train_scaling, parallel, fsdp (``python -m scripts.bench data --help`` describes each).
Topics:
  tables       the paper's Tables 1-3 end to end (tiny on the synthetic corpus, or paper size on BEAT2)
  evaluate     ``magjax evaluate``'s wall time, generation against scoring, and its BC readings
  held_out_bc  whether a trained stage 2 follows the beats of speech it never heard
  context      how much audio context the motion needs (a probe beside stage 2)
  sampler_settings  speed against quality of the sampler's settings (DDPM 50, DDIM 25/10, MAR's 64 passes...)
  heads        the per-token head's process side by side: DDPM, flow matching, MeanFlow
  hints        gesture hints judged on what they generate: in-filling, part hints, seams, cost
  face         the face's quality and what the fourth part costs
  stream       live gestures: latency, keep-up, what a smaller right context costs
  live_hubert  live chunks' HuBERT features: each way's cost and how far it moves the motion
  web          the browser page: microphone-to-frame latency, load, an hour's memory
  export       the time to write each export format, and retargeting onto other characters
  xpath        the denoiser's x path against its memory and compute floor
  device       everything on the accelerator it runs on, as BENCHMARKS.md's device table
"""

from __future__ import annotations

import importlib
import sys

from scripts.bench.sections import SECTIONS

TOPICS = ("tables", "evaluate", "held_out_bc", "context", "sampler_settings", "heads", "hints", "face", "stream", "live_hubert",
          "web", "export", "xpath", "device")


def main(argv: list[str] | None = None) -> int:
    """Run ``argv``'s topic (its ``main`` given the rest) or sections; no argument or ``--help``: this usage."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    if argv[0] in TOPICS:
        return importlib.import_module(f"scripts.bench.{argv[0]}").main(argv[1:])
    if argv[0] in SECTIONS:
        return importlib.import_module("scripts.bench.sections").main(argv)
    print(f"python -m scripts.bench: no topic or section {argv[0]!r}; one of {', '.join(TOPICS + SECTIONS)} "
          "(python -m scripts.bench --help)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
