"""``LiveConfig``: a live stream's timing, the one default of ``magjax stream``, ``magjax serve``, their
benchmarks and the library (a module without dependencies: the CLI reads it when it builds its flags)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class LiveConfig:
    """``right_context``: seconds of audio a live chunk's features wait for; ``hop``: seconds between a live
    stream's windows (the hop's latency against listening: BENCHMARKS.md, "Short hops"; None: the run's window
    hop, L - seed frames); ``hubert_context``: seconds of HuBERT frames before a live chunk that its transformer
    pass sees (``LiveHubert``; BENCHMARKS.md, "Live HuBERT"; None: each chunk's own HuBERT forward over its audio).
    Where a stream takes ``live=None`` it runs on the offline feature grid instead (equal to offline generation)."""

    right_context: float = 0.25
    hop: float | None = 0.5
    hubert_context: float | None = 2.0

    def __post_init__(self):
        if not self.right_context >= 0:
            raise ValueError(f"right_context must be >= 0 seconds, got {self.right_context}")
        if self.hop is not None and not self.hop > 0:
            raise ValueError(f"the hop must be > 0 seconds or None (the window hop), got {self.hop}")
        if self.hubert_context is not None and not self.hubert_context >= 0:
            raise ValueError(f"hubert_context must be >= 0 seconds or None (each chunk's own forward), got {self.hubert_context}")


LIVE = LiveConfig()
