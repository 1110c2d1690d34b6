"""HuBERT hidden states on the motion frame grid (the fusion block's high-level audio branch).

Two backends give the same numbers (tested to 1e-4 against transformers):

* ``flax`` (default): ``magjax.models.hubert`` with weights read from the checkpoint directory
  (safetensors without torch; a torch ``.bin`` with ``weights_only`` loading when torch is installed).
  Runs wherever JAX runs (CPU, GPU, TPU), one jitted forward per chunk length.
* ``torch``: transformers' ``HubertModel`` (needs the ``[torch]`` extra), the reference.

Long audio is cut into chunks with context on both sides; chunks of equal length run as one batch.
HuBERT frames (stride 320 samples, receptive field 400 at 16 kHz, both read from the model config) are
placed at their centre times and interpolated onto the frames.
"""

from __future__ import annotations

import functools
import json
import os

import jax
import numpy as np

from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import ModelFileError
from magjax.core.weights import read_state_dict
from magjax.features.audio import resample_to_frames
from magjax.features.provenance import hash_weights, quiet_transformers
from magjax.models.hubert import HubertConfig, HubertModel, hubert_params

BACKENDS = ("flax", "torch")


@functools.lru_cache(maxsize=8)
def _forward(config: HubertConfig, layer: int):
    """The jitted Flax HuBERT ``(params, audio [B, S], lengths [B]) -> hidden state [B, S / 320, D]`` of layer
    ``layer``, shared in this process by every extractor of that config (the params are an argument)."""
    model = HubertModel(config, layer)
    return jax.jit(lambda p, x, n: model.apply({"params": p}, x, n)[layer])


class HubertFeatures:
    """``HubertFeatures(model_dir, layer)(audio16k [S], n_frames) -> [T, D]`` float32.

    Args:
      model_dir: a directory saved by ``HubertModel.save_pretrained`` (config.json + weights), e.g. a
        local copy of ``facebook/hubert-base-ls960``.
      layer: which hidden state: 0 = the projected CNN features, L = the last transformer layer; negative
        values count from the end (-1 = last).
      backend: ``flax`` (no torch needed) or ``torch`` (transformers' model).
      chunk_seconds, context_seconds: chunking of long files.
      batch_size: chunks per forward pass.
    """

    sample_rate = SAMPLE_RATE
    BUCKET = 32000  # Flax backend: inputs are zero-padded to a multiple of 2 s (few compiled shapes)

    def __init__(self, model_dir: str, layer: int = -1, *, backend: str = "flax", chunk_seconds: float = 30.0,
                 context_seconds: float = 1.0, batch_size: int = 8, device: str = "cpu"):

        if not os.path.isdir(model_dir) or not os.path.exists(os.path.join(model_dir, "config.json")):
            raise ModelFileError(f"HuBERT checkpoint directory not found or has no config.json: {model_dir}")
        if backend not in BACKENDS:
            raise ModelFileError(f"unknown HuBERT backend {backend!r}; use one of {BACKENDS}")
        config = HubertConfig.from_json(model_dir)
        n_layers = config.num_hidden_layers
        if not -(n_layers + 1) <= layer <= n_layers:
            raise ModelFileError(f"HuBERT layer {layer} out of range for a {n_layers}-layer model (use 0..{n_layers} or -1)")
        self.layer = layer if layer >= 0 else n_layers + 1 + layer
        self.config, self.params = config, None  # params: the Flax backend's weights (``LiveHubert`` shares them)
        self._live_programs = None  # LiveHubert's jitted pieces, made on its first use
        self.dim = config.hidden_size
        self.stride, self.field = config.stride, config.receptive_field
        self.normalize = False
        pre = os.path.join(model_dir, "preprocessor_config.json")
        if os.path.exists(pre):
            with open(pre) as f:
                self.normalize = bool(json.load(f).get("do_normalize", True))
        self.chunk = int(chunk_seconds * self.sample_rate) // self.stride * self.stride
        self.context = int(context_seconds * self.sample_rate) // self.stride * self.stride
        self.batch_size, self.device, self.backend = batch_size, device, backend
        if backend == "flax":
            self._forward = self._flax_forward_fn(model_dir, config)
            extractor = "magjax.models.hubert (Flax)"
        else:
            self._forward = self._torch_forward_fn(model_dir)
            extractor = "transformers.HubertModel"
        self.provenance = {
            "extractor": extractor, "model_path": os.path.abspath(model_dir), "weights_sha256": hash_weights(model_dir),
            "layer": self.layer, "normalize": self.normalize, "chunk_seconds": chunk_seconds,
            "context_seconds": context_seconds,
        }

    def _normalized(self, batch: np.ndarray) -> np.ndarray:
        batch = np.asarray(batch, np.float32)
        if not self.normalize:
            return batch
        mean = batch.mean(-1, keepdims=True, dtype=np.float64)
        var = batch.var(-1, keepdims=True, dtype=np.float64)
        return ((batch - mean) / np.sqrt(var + 1e-7)).astype(np.float32)

    def _flax_forward_fn(self, model_dir, config):
        try:
            params = hubert_params(read_state_dict(model_dir), config, n_layers=self.layer)
        except ModelFileError as exc:
            raise ModelFileError(f"{model_dir}: cannot load HuBERT weights ({exc})") from None
        self.params = params
        apply = _forward(config, self.layer)

        def forward(batch, lengths, width=None):
            # zero-pad to ``width`` samples, or to a bucket of BUCKET samples: one compiled shape serves every
            # length up to it (the valid frames equal the unpadded forward; see HubertModel)
            if width is None or width < batch.shape[1]:
                width = -(-batch.shape[1] // self.BUCKET) * self.BUCKET
            x = np.zeros((len(batch), width), np.float32)
            for i, n in enumerate(lengths):
                x[i, :n] = self._normalized(batch[i : i + 1, :n])[0]
            hidden = np.asarray(apply(params, x, np.asarray(lengths, np.int32)))
            return [h[: config.n_frames(n)] for h, n in zip(hidden, lengths, strict=True)]

        return forward

    def _torch_forward_fn(self, model_dir):
        try:
            quiet_transformers()
            import torch
            import transformers
        except ImportError:
            raise ModelFileError("the torch HuBERT backend needs the [torch] extra: pip install 'magjax[torch]' (or use --hubert-backend "
                                 "flax)") from None
        try:
            model = transformers.HubertModel.from_pretrained(model_dir).eval().to(self.device)
        except (OSError, ValueError) as exc:
            raise ModelFileError(f"{model_dir}: cannot load HuBERT ({exc})") from None

        def forward(batch, lengths, width=None):  # rows of one length (no padding: transformers' unpadded forward)
            x = torch.from_numpy(self._normalized(batch)).to(self.device)
            with torch.no_grad():
                out = model(x, output_hidden_states=True)
            return list(out.hidden_states[self.layer].float().cpu().numpy())

        return forward

    def frames(self, audio: np.ndarray, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hidden states of the whole file and their centre times: ([N, D], [N] seconds). ``width``: the
        Flax forward's input is zero-padded to this many samples when it fits (one compiled shape for a
        caller whose inputs have a known largest length, the live chunks); default ``BUCKET`` multiples."""
        audio = np.asarray(audio, np.float32)
        n = len(audio)
        pieces = []  # (chunk start, input start, input end)
        for start in range(0, max(n, 1), self.chunk):
            pieces.append((start, max(0, start - self.context), min(n, start + self.chunk + self.context)))
        results: dict[int, np.ndarray] = {}
        groups: dict[int, list[int]] = {}  # torch: by exact length; flax: by padded bucket
        for i, (_, a, b) in enumerate(pieces):
            if b - a < self.field:
                results[i] = np.zeros((0, self.dim), np.float32)
                continue
            key = b - a if self.backend == "torch" else -(-(b - a) // self.BUCKET)
            groups.setdefault(key, []).append(i)
        for members in groups.values():
            for k in range(0, len(members), self.batch_size):
                group = members[k : k + self.batch_size]
                lengths = [pieces[i][2] - pieces[i][1] for i in group]
                batch = np.zeros((len(group), max(lengths)), np.float32)
                for j, i in enumerate(group):
                    batch[j, : lengths[j]] = audio[pieces[i][1] : pieces[i][2]]
                for i, hidden in zip(group, self._forward(batch, lengths, width), strict=True):
                    results[i] = hidden
        feats, times = [], []
        for i, (start, a, _) in enumerate(pieces):
            hidden = results[i]
            centre = a + np.arange(len(hidden)) * self.stride + self.field / 2
            keep = (centre >= start) & (centre < start + self.chunk)
            feats.append(hidden[keep])
            times.append(centre[keep] / self.sample_rate)
        return np.concatenate(feats), np.concatenate(times)

    def __call__(self, audio: np.ndarray, n_frames: int, fps: int = FPS, width: int | None = None) -> np.ndarray:
        """16-kHz ``audio`` [S] -> [n_frames, dim] at ``fps``: the chosen layer's features resampled to the motion's
        frames (zeros when too short)."""
        feats, times = self.frames(audio, width)
        if len(times) == 0:
            return np.zeros((n_frames, self.dim), np.float32)
        return resample_to_frames(feats, times, n_frames, fps)
