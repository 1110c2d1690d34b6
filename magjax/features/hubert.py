"""HuBERT hidden states on the motion frame grid (the fusion block's high-level audio branch).

Runs transformers' torch ``HubertModel`` loaded from a local checkpoint directory (a Flax port that
needs no torch is a later issue). Long audio is cut into chunks with context on both sides; chunks of
equal length run as one batch. HuBERT frames (stride 320 samples, receptive field 400 at 16 kHz, both
read from the model config) are placed at their centre times and interpolated onto the frames.
"""

from __future__ import annotations

import os

import numpy as np

from magjax.errors import ModelFileError
from magjax.features.audio import resample_to_frames
from magjax.features.provenance import hash_weights, quiet_transformers


class HubertFeatures:
    """``HubertFeatures(model_dir, layer)(audio16k [S], n_frames) -> [T, D]`` float32.

    Args:
      model_dir: a directory saved by ``HubertModel.save_pretrained`` (config.json + weights), e.g. a
        local copy of ``facebook/hubert-base-ls960``.
      layer: which hidden state: 0 = the projected CNN features, L = the last transformer layer; negative
        values count from the end (-1 = last).
      chunk_seconds, context_seconds: chunking of long files.
      batch_size: chunks per forward pass.
    """

    sample_rate = 16000

    def __init__(self, model_dir: str, layer: int = -1, *, chunk_seconds: float = 30.0, context_seconds: float = 1.0,
                 batch_size: int = 8, device: str = "cpu"):
        if not os.path.isdir(model_dir) or not os.path.exists(os.path.join(model_dir, "config.json")):
            raise ModelFileError(f"HuBERT checkpoint directory not found or has no config.json: {model_dir}")
        quiet_transformers()
        import torch
        import transformers

        try:
            config = transformers.AutoConfig.from_pretrained(model_dir)
            if config.model_type != "hubert":
                raise ModelFileError(f"{model_dir}: a {config.model_type!r} checkpoint, not HuBERT")
            self.model = transformers.HubertModel.from_pretrained(model_dir).eval().to(device)
        except (OSError, ValueError) as exc:
            raise ModelFileError(f"{model_dir}: cannot load HuBERT ({exc})") from None
        n_layers = config.num_hidden_layers
        if not -(n_layers + 1) <= layer <= n_layers:
            raise ModelFileError(f"HuBERT layer {layer} out of range for a {n_layers}-layer model (use 0..{n_layers} or -1)")
        self.layer = layer if layer >= 0 else n_layers + 1 + layer
        self.dim = config.hidden_size
        self.stride = int(np.prod(config.conv_stride))
        field = 1
        for k, s in zip(reversed(config.conv_kernel), reversed(config.conv_stride)):
            field = (field - 1) * s + k
        self.field = field
        self.normalize = False
        pre = os.path.join(model_dir, "preprocessor_config.json")
        if os.path.exists(pre):
            self.normalize = bool(transformers.Wav2Vec2FeatureExtractor.from_pretrained(model_dir).do_normalize)
        self.chunk = int(chunk_seconds * self.sample_rate) // self.stride * self.stride
        self.context = int(context_seconds * self.sample_rate) // self.stride * self.stride
        self.batch_size, self.device, self._torch = batch_size, device, torch
        self.provenance = {
            "extractor": "transformers.HubertModel", "transformers": transformers.__version__,
            "model_path": os.path.abspath(model_dir), "weights_sha256": hash_weights(model_dir),
            "layer": self.layer, "normalize": self.normalize, "chunk_seconds": chunk_seconds,
            "context_seconds": context_seconds,
        }

    def _forward(self, batch: np.ndarray) -> np.ndarray:
        torch = self._torch
        x = torch.from_numpy(batch).to(self.device)
        if self.normalize:
            x = (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, keepdim=True, unbiased=False) + 1e-7)
        with torch.no_grad():
            out = self.model(x, output_hidden_states=True)
        return out.hidden_states[self.layer].float().cpu().numpy()

    def frames(self, audio: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hidden states of the whole file and their centre times: ([N, D], [N] seconds)."""
        audio = np.asarray(audio, np.float32)
        n = len(audio)
        pieces = []  # (chunk start, input start, input end)
        for start in range(0, max(n, 1), self.chunk):
            pieces.append((start, max(0, start - self.context), min(n, start + self.chunk + self.context)))
        results: dict[int, np.ndarray] = {}
        by_length: dict[int, list[int]] = {}
        for i, (_, a, b) in enumerate(pieces):
            by_length.setdefault(b - a, []).append(i)
        for length, members in by_length.items():
            if length < self.field:
                for i in members:
                    results[i] = np.zeros((0, self.dim), np.float32)
                continue
            for k in range(0, len(members), self.batch_size):
                group = members[k : k + self.batch_size]
                batch = np.stack([audio[pieces[i][1] : pieces[i][2]] for i in group])
                for i, hidden in zip(group, self._forward(batch)):
                    results[i] = hidden
        feats, times = [], []
        for i, (start, a, _) in enumerate(pieces):
            hidden = results[i]
            centre = a + np.arange(len(hidden)) * self.stride + self.field / 2
            keep = (centre >= start) & (centre < start + self.chunk)
            feats.append(hidden[keep])
            times.append(centre[keep] / self.sample_rate)
        return np.concatenate(feats), np.concatenate(times)

    def __call__(self, audio: np.ndarray, n_frames: int, fps: int = 30) -> np.ndarray:
        feats, times = self.frames(audio)
        if len(times) == 0:
            return np.zeros((n_frames, self.dim), np.float32)
        return resample_to_frames(feats, times, n_frames, fps)
