"""Weight files and key mapping: torch state_dicts (upstream key names) <-> magjax's Flax params, both directions.

The mapping is structural: a torch key ``a.main.3.weight`` is the Flax path ``a / main_3 / kernel``
(a numeric segment joins the name before it), with

* Conv1d ``weight`` [out, in, k]  <->  ``kernel`` [k, in, out]
* Linear ``weight`` [out, in]     <->  ``kernel`` [in, out]
* Embedding ``X.weight`` [K, D]      <->  ``X / embedding`` [K, D] (told apart from Linear by the expected tree)
* LayerNorm ``weight`` [C]         <->  ``scale`` [C]
* ``bias`` and bare parameters (``logit_scale``) as they are.

``torch_to_flax`` reports unknown or missing keys by name when given the expected Flax tree. Each model's own
mapping (HuBERT, MAR's DiffLoss, EMAGE's FGD evaluator) lives beside the model; ``magjax convert`` is
``magjax.commands.convert``. Nothing here imports a model.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from magjax.core.errors import ModelFileError

_NUM = re.compile(r"^\d+$")


def _flax_path(key: str) -> tuple[str, ...]:
    out: list[str] = []
    for seg in key.split("."):
        if _NUM.match(seg) and out:
            out[-1] = f"{out[-1]}_{seg}"
        else:
            out.append(seg)
    return tuple(out)


def _torch_key(path: tuple[str, ...]) -> str:
    segs = []
    for seg in path:
        m = re.match(r"^(.*?)((?:_\d+)+)$", seg)  # layers_0_0 -> layers.0.0
        segs.extend([m.group(1), *m.group(2)[1:].split("_")] if m else [seg])
    return ".".join(segs)


def torch_to_flax(state_dict: Mapping[str, np.ndarray], expected=None, *, strip_prefix: str = "module.") -> dict:
    """A torch state_dict (tensors or arrays) -> nested Flax params (numpy float32).

    Args:
      expected: a Flax params tree to check against (names and shapes); mismatches raise ModelFileError.
      strip_prefix: removed from keys that start with it (DataParallel's ``module.``).
    """
    params: dict = {}
    # 2-D weights are Linear kernels unless the expected tree (or the common names) say Embedding
    embeddings = {k for k, _ in _flatten(expected)} if expected is not None else set()
    embeddings = {k for k in embeddings if k[-1] == "embedding"}
    for key, value in state_dict.items():
        if strip_prefix and key.startswith(strip_prefix):
            key = key[len(strip_prefix):]
        arr = value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
        path = list(_flax_path(key))
        leaf = path.pop()
        if leaf == "weight" and tuple(path) + ("embedding",) in embeddings:
            leaf = "embedding"  # nn.Embedding <-> nn.Embed (no transpose)
        elif leaf == "weight" and arr.ndim == 1:
            leaf = "scale"  # LayerNorm / GroupNorm
        elif leaf == "weight":
            leaf = "kernel"
            arr = arr.transpose(2, 1, 0) if arr.ndim == 3 else arr.T
        node = params
        for seg in path:
            node = node.setdefault(seg, {})
        node[leaf] = np.array(arr, np.float32, order="C")  # (ascontiguousarray would make 0-d arrays 1-d)
    if expected is not None:
        _check(params, expected)
    return params


def flax_to_torch(params) -> dict[str, np.ndarray]:
    """Nested Flax params -> a flat {torch key: numpy array} (wrap with torch.from_numpy to load)."""
    out = {}

    def walk(node, path):
        for name, value in node.items():
            if isinstance(value, Mapping):
                walk(value, path + (name,))
                continue
            arr = np.asarray(value, np.float32)
            if name == "kernel":
                key = _torch_key(path) + ".weight"
                arr = arr.transpose(2, 1, 0) if arr.ndim == 3 else arr.T
            elif name == "scale" or name == "embedding":
                key = _torch_key(path) + ".weight"
            else:
                key = _torch_key(path + (name,)) if path else name
            out[key] = np.array(arr, order="C")

    walk(params, ())
    return out


def _flatten(tree, prefix=()):
    for k, v in tree.items():
        if isinstance(v, Mapping):
            yield from _flatten(v, prefix + (k,))
        else:
            yield prefix + (k,), np.shape(v)


def _check(params, expected):
    got, want = dict(_flatten(params)), dict(_flatten(expected))
    unknown = sorted("/".join(k) for k in got.keys() - want.keys())
    missing = sorted("/".join(k) for k in want.keys() - got.keys())
    wrong = sorted(f"{'/'.join(k)} {got[k]} != {want[k]}" for k in got.keys() & want.keys() if tuple(got[k]) != tuple(want[k]))
    if unknown or missing or wrong:
        parts = []
        if unknown:
            parts.append(f"unknown keys {unknown[:8]}")
        if missing:
            parts.append(f"missing keys {missing[:8]}")
        if wrong:
            parts.append(f"shape mismatches {wrong[:8]}")
        raise ModelFileError("state_dict does not match the model: " + "; ".join(parts))


def read_state_dict(path: str) -> dict[str, np.ndarray]:
    """A weights file -> {key: numpy array}. ``.safetensors`` (or a ``*.safetensors.index.json`` of shards,
    or a directory holding either) loads without torch; ``.bin``/``.pt``/``.pth`` need torch and load with
    ``weights_only=True`` (never unpickling code). EMAGE's ``{"model_state": ...}`` wrapper is unwrapped."""

    if os.path.isdir(path):
        for name in ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin"):
            if os.path.exists(os.path.join(path, name)):
                return read_state_dict(os.path.join(path, name))
        raise ModelFileError(f"{path}: no model.safetensors, model.safetensors.index.json or pytorch_model.bin in this directory")
    if not os.path.exists(path):
        raise ModelFileError(f"weights file not found: {path}")
    if path.endswith(".index.json"):
        try:
            with open(path) as f:
                shards = sorted(set(json.load(f)["weight_map"].values()))
        except (OSError, ValueError, KeyError) as exc:
            raise ModelFileError(f"{path}: not a safetensors shard index ({exc})") from None
        out: dict[str, np.ndarray] = {}
        for shard in shards:
            out.update(read_state_dict(os.path.join(os.path.dirname(path), shard)))
        return out
    if path.endswith(".safetensors"):
        try:
            return dict(load_file(path))
        except (SafetensorError, OSError, ValueError) as exc:
            raise ModelFileError(f"{path}: corrupt or truncated safetensors file ({exc}); re-download or re-convert it") from None
    try:
        import torch
    except ImportError:
        raise ModelFileError(f"{path}: reading a torch file needs torch (pip install 'magjax[torch]'), or convert it to "
                             f".safetensors") from None
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelFileError(f"{path}: not a readable torch state_dict ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})") from None
    if isinstance(sd, dict) and "model_state" in sd:
        sd = sd["model_state"]
    if not isinstance(sd, dict):
        raise ModelFileError(f"{path}: holds a {type(sd).__name__}, not a state_dict")
    return {k: v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v) for k, v in sd.items()}


def write_state_dict(state_dict: Mapping[str, np.ndarray], path: str) -> None:
    """{key: array} -> ``.safetensors`` (no torch needed) or ``.bin``/``.pt`` (torch.save of tensors).
    Written to a temporary name and renamed, so a crash never leaves a half-written file."""

    tmp = f"{path}.tmp-{os.getpid()}"
    arrays = {k: np.ascontiguousarray(v) for k, v in state_dict.items()}
    if path.endswith(".safetensors"):
        save_file(arrays, tmp)
    else:
        import torch

        torch.save({k: torch.from_numpy(v.copy()) for k, v in arrays.items()}, tmp)
    os.replace(tmp, path)


PARAMS_FORMAT = "magjax-flax-params"


def save_flax_params(params, path: str, kind: str = "generic") -> None:
    """Nested Flax params -> a ``.safetensors`` file whose keys are the '/'-joined param paths
    (``encoder/layers_0/attention/q_proj/kernel``), metadata ``format`` and ``kind``. No pickle."""

    if not path.endswith(".safetensors"):
        raise ModelFileError(f"{path}: Flax params are written as .safetensors; give a name ending in .safetensors")
    flat = {"/".join(k): np.ascontiguousarray(np.asarray(v, np.float32)) for k, v in flatten_arrays(params)}
    tmp = f"{path}.tmp-{os.getpid()}"
    save_file(flat, tmp, metadata={"format": PARAMS_FORMAT, "kind": kind})
    os.replace(tmp, path)


def load_flax_params(path: str) -> tuple[dict, str]:
    """(nested params, kind) of a file written by ``save_flax_params``."""
    try:
        with safe_open(path, "numpy") as f:
            meta = f.metadata() or {}
            flat = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safetensors' handle has keys(), no __iter__)
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(f"{path}: not a readable .safetensors file ({exc})") from None
    if meta.get("format") != PARAMS_FORMAT:
        raise ModelFileError(f"{path}: not a magjax Flax params file (a torch state_dict? convert it with --from torch)")
    params: dict = {}
    for key, value in flat.items():
        node = params
        *path_, leaf = key.split("/")
        for seg in path_:
            node = node.setdefault(seg, {})
        node[leaf] = value
    return params, meta.get("kind", "generic")


def flatten_arrays(tree, prefix=()):
    """(path tuple, leaf) pairs of a nested mapping, depth first."""
    for k, v in tree.items():
        if isinstance(v, Mapping):
            yield from flatten_arrays(v, prefix + (k,))
        else:
            yield prefix + (k,), v
