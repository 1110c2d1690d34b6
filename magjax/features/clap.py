"""Frozen audio-text embeddings, the contrastive targets of MTA-VAE.

``AudioTextEmbedder`` is the small interface MTA-VAE's data needs: embed audio clips and texts into one
space of width ``dim``. ``ClapEmbedder`` implements it with transformers' ``ClapModel`` loaded from a
local directory (the paper uses WavCaps' 1024-d space; any model behind this interface works).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Protocol

import librosa
import numpy as np

from magjax.core.errors import ModelFileError
from magjax.features.provenance import hash_weights, quiet_transformers


class AudioTextEmbedder(Protocol):
    """What the alignment targets come from: ``dim``, ``provenance`` (the weights' identity), ``embed_audio`` and
    ``embed_text``."""

    dim: int
    provenance: dict

    def embed_audio(self, clips: Sequence[np.ndarray], sample_rate: int) -> np.ndarray:
        """Mono clips at ``sample_rate`` -> [N, dim] float32."""

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """Strings -> [N, dim] float32."""


class ClapEmbedder:
    """CLAP projections (``get_audio_features`` / ``get_text_features``), not L2-normalised.

    Audio is resampled to the feature extractor's rate (48 kHz for CLAP). Clips longer than the
    extractor's ``max_length_s`` are cropped by its ``rand_trunc`` (non-fusion models) or fused
    (fusion models); the crop position comes from numpy's global RNG, which is seeded here so that
    extraction is deterministic.
    """

    def __init__(self, model_dir: str, *, batch_size: int = 16, device: str = "cpu", seed: int = 0):
        if not os.path.isdir(model_dir) or not os.path.exists(os.path.join(model_dir, "config.json")):
            raise ModelFileError(f"CLAP model directory not found or has no config.json: {model_dir}")
        quiet_transformers()
        import torch
        import transformers

        try:
            self.model = transformers.ClapModel.from_pretrained(model_dir).eval().to(device)
            self.processor = transformers.ClapProcessor.from_pretrained(model_dir)
        except (OSError, ValueError, TypeError) as exc:
            raise ModelFileError(f"{model_dir}: cannot load a CLAP model and processor ({exc})") from None
        self.dim = int(self.model.config.projection_dim)
        self.fusion = bool(getattr(self.model.config.audio_config, "enable_fusion", False))
        self.rate = int(self.processor.feature_extractor.sampling_rate)
        # RoBERTa-style position ids start at padding_idx + 1 = 2: long transcripts are truncated to fit
        positions = int(self.model.config.text_config.max_position_embeddings) - 2
        self.max_text_tokens = min(int(getattr(self.processor.tokenizer, "model_max_length", positions) or positions), positions)
        self.batch_size, self.device, self.seed, self._torch = batch_size, device, seed, torch
        self.provenance = {
            "extractor": "transformers.ClapModel", "transformers": transformers.__version__,
            "model_path": os.path.abspath(model_dir), "weights_sha256": hash_weights(model_dir),
            "dim": self.dim, "sample_rate": self.rate, "normalized": False,
        }

    @staticmethod
    def _pooled(out):
        return getattr(out, "pooler_output", out)

    def embed_audio(self, clips: Sequence[np.ndarray], sample_rate: int) -> np.ndarray:
        """Mono clips at ``sample_rate`` -> [N, dim] float32 CLAP audio projections, batched (``batch_size``)."""
        torch = self._torch
        np.random.seed(self.seed)
        out = []
        for k in range(0, len(clips), self.batch_size):
            batch = [librosa.resample(np.asarray(c, np.float32), orig_sr=sample_rate, target_sr=self.rate)
                     if sample_rate != self.rate else np.asarray(c, np.float32) for c in clips[k : k + self.batch_size]]
            inputs = self.processor(audio=batch, sampling_rate=self.rate, return_tensors="pt",
                                    truncation="fusion" if self.fusion else "rand_trunc")
            with torch.no_grad():
                emb = self._pooled(self.model.get_audio_features(**{k2: v.to(self.device) for k2, v in inputs.items()}))
            out.append(emb.float().cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, self.dim), np.float32)

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """Strings -> [N, dim] float32 CLAP text projections (at most ``max_text_tokens`` tokens each)."""
        torch = self._torch
        out = []
        for k in range(0, len(texts), self.batch_size):
            inputs = self.processor(text=list(texts[k : k + self.batch_size]), return_tensors="pt", padding=True,
                                    truncation=True, max_length=self.max_text_tokens)
            with torch.no_grad():
                emb = self._pooled(self.model.get_text_features(**{k2: v.to(self.device) for k2, v in inputs.items()}))
            out.append(emb.float().cpu().numpy())
        return np.concatenate(out) if out else np.zeros((0, self.dim), np.float32)
