"""Provenance records for extracted features: which extractor, which weights (hashed), which settings."""

from __future__ import annotations

import hashlib
import os

_WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth", ".msgpack", ".npz")


def hash_weights(model_dir: str) -> str:
    """sha256 over the weight files of a model directory (names and bytes, sorted), hex."""
    h = hashlib.sha256()
    files = sorted(f for f in os.listdir(model_dir) if f.endswith(_WEIGHT_SUFFIXES))
    for name in files:
        h.update(name.encode())
        with open(os.path.join(model_dir, name), "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def quiet_transformers() -> None:
    """No download attempts and no progress bars from transformers (everything loads from local paths)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
    import transformers

    transformers.utils.logging.disable_progress_bar()
    transformers.utils.logging.set_verbosity_error()
