"""``LiveConfig``: a live stream's timing, the one default of ``magjax stream``, ``magjax serve``, their
benchmarks and the library (a module without dependencies: the CLI reads it when it builds its flags)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class LiveConfig:
    """``right_context``: seconds of audio a live chunk's features wait for; ``hop``: seconds between a live
    stream's windows (the hop's latency against listening: BENCHMARKS.md, "Short hops"); ``hubert_context``:
    seconds of HuBERT frames before a live chunk that its transformer pass sees (``LiveHubert``; BENCHMARKS.md,
    "Live HuBERT")."""

    right_context: float = 0.25
    hop: float = 0.5
    hubert_context: float = 2.0


LIVE = LiveConfig()
