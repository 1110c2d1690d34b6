"""``ServeLimits``: the bounds of ``magjax serve`` (a module without dependencies: the CLI reads its defaults when it
builds its flags, and ``StudioConfig`` takes them from here)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ServeLimits:
    """``queue`` uploads waiting at most; ``max_live`` live streams at once (one fits two cores at paper size);
    uploads up to ``max_upload_mb``; ``live_backlog`` seconds of a live stream's audio waiting at most (past it the
    socket is refused); ``keep_results`` finished uploads kept (files and result motion) at most, within ``keep_mb``
    of disk (the oldest finished removed first)."""

    queue: int = 4
    max_live: int = 1
    max_upload_mb: float = 50.0
    live_backlog: float = 10.0
    keep_results: int = 20
    keep_mb: float = 2000.0


SERVE = ServeLimits()
