"""Weights between torch state_dicts (upstream key names) and magjax's Flax params, both directions.

The mapping is structural: a torch key ``a.main.3.weight`` is the Flax path ``a / main_3 / kernel``
(a numeric segment joins the name before it), with

* Conv1d ``weight`` [out, in, k]  <->  ``kernel`` [k, in, out]
* Linear ``weight`` [out, in]     <->  ``kernel`` [in, out]
* Embedding ``X.weight`` [K, D]      <->  ``X / embedding`` [K, D] (told apart from Linear by the expected tree)
* LayerNorm ``weight`` [C]         <->  ``scale`` [C]
* ``bias`` and bare parameters (``logit_scale``) as they are.

``torch_to_flax`` reports unknown or missing keys by name when given the expected Flax tree.
"""

from __future__ import annotations

import json
import os
import re
from typing import Mapping

import jax
import numpy as np

from magjax.body.skeleton import PARENTS
from magjax.errors import ModelFileError
from magjax.models.configs import DiffLossConfig, FGDConfig
from magjax.models.diffloss import SimpleMLPAdaLN
from magjax.models.fgd_encoder import FGDAutoencoder, encoder_topology
from magjax.models.hubert import HubertConfig, HubertModel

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
            elif name == "scale":
                key = _torch_key(path) + ".weight"
            elif name == "embedding":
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


class MarDiffLoss:
    """magjax's Flax denoiser with params converted from an upstream MAR DiffLoss state_dict.

    ``MarDiffLoss(state_dict)(x [N, C], t [N] int, c [N, Z]) -> [N, C or 2C]``; ``.config`` is the
    ``DiffLossConfig`` read off the tensor shapes, ``.params`` the Flax params.
    """

    def __init__(self, state_dict: Mapping, strip=("module.", "net.")):
        sd = {}
        for key, value in state_dict.items():
            for prefix in strip:
                if key.startswith(prefix):
                    key = key[len(prefix):]
            sd[key] = value
        try:
            width, token_dim = np.shape(sd["input_proj.weight"])
            cond_dim = np.shape(sd["cond_embed.weight"])[1]
            freq_dim = np.shape(sd["time_embed.mlp.0.weight"])[1]
            out_dim = np.shape(sd["final_layer.linear.weight"])[0]
        except KeyError as exc:
            raise ModelFileError(f"not a MAR DiffLoss state_dict: no {exc.args[0]!r} (keys look like net.input_proj.weight)") from None
        depth = len({k.split(".")[1] for k in sd if k.startswith("res_blocks.")})
        self.config = DiffLossConfig(token_dim=int(token_dim), cond_dim=int(cond_dim), width=int(width), depth=depth,
                                     learn_sigma=int(out_dim) == 2 * int(token_dim), freq_dim=int(freq_dim))
        self.model = SimpleMLPAdaLN(self.config)
        expected = jax.eval_shape(self.model.init, jax.random.key(0), np.zeros((1, token_dim), np.float32),
                                  np.zeros((1,), np.int32), np.zeros((1, cond_dim), np.float32))["params"]
        self.params = torch_to_flax(sd, expected=expected, strip_prefix="")
        self._apply = jax.jit(lambda p, x, t, c: self.model.apply({"params": p}, x, t, c))

    def __call__(self, x, t, c):
        return self._apply(self.params, x, t, c)


def mar_diffloss(state_dict: Mapping) -> MarDiffLoss:
    """An upstream MAR DiffLoss state_dict (``net.*`` keys accepted) -> callable ``f(x, t, c)``."""
    return MarDiffLoss(state_dict)


def emage_fgd_state(state_dict: Mapping, parents=None) -> tuple[dict, "FGDConfig"]:
    """An EMAGE ``VAESKConv`` state_dict (``AESKConv_240_100.bin``; ``module.`` stripped) -> (Flax params of
    ``FGDAutoencoder``, its config). The stored SkeletonConv masks and pooling matrices must equal the ones
    magjax derives from ``parents`` (the SMPL-X kinematic tree; EMAGE reads ``kintree_table[0]`` of
    ``SMPLX_NEUTRAL_2020.npz``); a mismatch names the first differing key."""

    parents = tuple(int(p) for p in (PARENTS if parents is None else parents))
    sd = {(k[len("module."):] if k.startswith("module.") else k): (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v))
          for k, v in state_dict.items()}
    if "encoder.layers.0.0.residual.0.weight" not in sd:
        raise ModelFileError("not an EMAGE FGD evaluator (VAESKConv) state_dict: no 'encoder.layers.0.0.residual.0.weight'")
    cfg = _fgd_config(sd, len(parents))
    try:
        topology = encoder_topology(cfg, parents)
    except ValueError as exc:
        raise ModelFileError(f"the checkpoint does not fit this kinematic tree: {exc}") from None
    for i, topo in enumerate(topology):
        for name, k in (("residual.0", 4), ("shortcut", 1)):
            key = f"encoder.layers.{i}.0.{name}.mask"
            if key in sd and not np.array_equal(sd.pop(key), topo.conv_mask(k).transpose(2, 1, 0)):
                raise ModelFileError(f"{key} differs from the mask of this kinematic tree; pass the parents of the SMPL-X model EMAGE used")
        key = f"encoder.layers.{i}.0.common.0.weight"
        if topo.pooled:
            if key not in sd or not np.allclose(sd.pop(key), topo.pool_matrix()):
                raise ModelFileError(f"{key} missing or differs from the skeleton pooling of this kinematic tree")
    model = FGDAutoencoder(cfg, parents)
    expected = jax.eval_shape(model.init, jax.random.key(0), np.zeros((1, cfg.window, cfg.in_dim), np.float32))["params"]
    return torch_to_flax(sd, expected=expected, strip_prefix=""), cfg


def _fgd_config(sd, n_joints: int):
    """FGDConfig read off the tensor shapes of a VAESKConv state_dict."""

    layers = len({k.split(".")[2] for k in sd if k.startswith("encoder.layers.")})
    length = int(np.shape(sd["fc_mu.weight"])[0])
    in_dim = int(np.shape(sd["encoder.layers.0.0.residual.0.weight"])[1])
    grow = []
    for i in range(layers):
        c_out, c_in = np.shape(sd[f"encoder.layers.{i}.0.residual.0.weight"])[:2]
        grow.append(int(round(c_out / c_in)))
    return FGDConfig(in_dim=in_dim, length=length, layers=layers, grow=tuple(grow), channel_base=in_dim // n_joints)


def emage_fgd_state_dict(params, parents=None) -> dict[str, np.ndarray]:
    """Flax ``FGDAutoencoder`` params -> an EMAGE VAESKConv state_dict with its SkeletonConv masks and
    pooling matrices (what EMAGE's ``load_state_dict(strict=True)`` expects)."""

    parents = tuple(int(p) for p in (PARENTS if parents is None else parents))
    sd = flax_to_torch(params)
    for i, topo in enumerate(encoder_topology(_fgd_config(sd, len(parents)), parents)):
        sd[f"encoder.layers.{i}.0.residual.0.mask"] = np.ascontiguousarray(topo.conv_mask(4).transpose(2, 1, 0), np.float32)
        sd[f"encoder.layers.{i}.0.shortcut.mask"] = np.ascontiguousarray(topo.conv_mask(1).transpose(2, 1, 0), np.float32)
        if topo.pooled:
            sd[f"encoder.layers.{i}.0.common.0.weight"] = np.asarray(topo.pool_matrix(), np.float32)
    return sd


def emage_fgd_encoder(state_dict: Mapping, parents=None):
    """EMAGE's FGD evaluator as a callable: ``f(rot6d [B, T, 330]) -> features [B, T/16, 240]`` (jitted;
    T a multiple of 16; EMAGE feeds whole test sequences cut to a multiple of 32)."""

    params, cfg = emage_fgd_state(state_dict, parents)
    model = FGDAutoencoder(cfg, tuple(int(p) for p in parents) if parents is not None else FGDAutoencoder.parents)
    apply = jax.jit(lambda p, x: model.apply({"params": p}, x, method=FGDAutoencoder.encode))
    f = lambda rot6d: apply(params, rot6d)
    f.params, f.config = params, cfg
    return f


# ---------------------------------------------------------------------------------------------------
# Reading and writing state_dict files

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
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        try:
            return dict(load_file(path))
        except (SafetensorError, OSError, ValueError) as exc:
            raise ModelFileError(f"{path}: corrupt or truncated safetensors file ({exc}); re-download or re-convert it") from None
    try:
        import torch
    except ImportError:
        raise ModelFileError(f"{path}: reading a torch file needs torch (pip install 'magjax[torch]'), or convert it to .safetensors") from None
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
        from safetensors.numpy import save_file

        save_file(arrays, tmp)
    else:
        import torch

        torch.save({k: torch.from_numpy(v.copy()) for k, v in arrays.items()}, tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------------
# HuBERT (transformers HubertModel keys)

_HUBERT_IGNORED = ("masked_spec_embed", "lm_head.", "final_proj.", "label_embs_concat", "projector.", "classifier.")


def hubert_params(state_dict: Mapping, cfg, n_layers: int | None = None) -> dict:
    """A transformers ``HubertModel`` / ``HubertForCTC`` state_dict -> Flax params of
    ``magjax.models.hubert.HubertModel(cfg, n_layers)``. ``hubert.`` prefixes are stripped; weight-norm
    factors are accepted under both torch spellings (``weight_g``/``weight_v`` and
    ``parametrizations.weight.original0/1``); training-only tensors (``masked_spec_embed``, CTC heads)
    are dropped; layers past ``n_layers`` are dropped. Unknown or missing keys raise ModelFileError."""

    n = cfg.num_hidden_layers if n_layers is None else n_layers
    sd = {}
    for key, value in state_dict.items():
        for prefix in ("module.", "hubert."):
            if key.startswith(prefix):
                key = key[len(prefix):]
        if key.startswith(_HUBERT_IGNORED):
            continue
        key = key.replace("conv.parametrizations.weight.original0", "conv.weight_g")
        key = key.replace("conv.parametrizations.weight.original1", "conv.weight_v")
        if key.startswith("encoder.layers.") and int(key.split(".")[2]) >= n:
            continue
        if key.startswith("encoder.layer_norm.") and cfg.do_stable_layer_norm and n < cfg.num_hidden_layers:
            continue
        sd[key] = value
    model = HubertModel(cfg, n)
    expected = jax.eval_shape(model.init, jax.random.key(0), np.zeros((1, cfg.receptive_field), np.float32))["params"]
    return torch_to_flax(sd, expected=expected, strip_prefix="")


def hubert_state_dict(params) -> dict[str, np.ndarray]:
    """Flax HuBERT params -> a state_dict that ``transformers.HubertModel.load_state_dict`` takes
    (weight norm under torch's ``parametrizations`` names; ``masked_spec_embed`` is not included)."""
    out = {}
    for key, value in flax_to_torch(params).items():
        key = key.replace("conv.weight_g", "conv.parametrizations.weight.original0")
        key = key.replace("conv.weight_v", "conv.parametrizations.weight.original1")
        out[key] = value
    return out


# ---------------------------------------------------------------------------------------------------
# Flax params files and `magjax convert`

PARAMS_FORMAT = "magjax-flax-params"
KINDS = ("hubert", "diffloss", "fgd", "vae", "mmag", "generic")


def save_flax_params(params, path: str, kind: str = "generic") -> None:
    """Nested Flax params -> a ``.safetensors`` file whose keys are the '/'-joined param paths
    (``encoder/layers_0/attention/q_proj/kernel``), metadata ``format`` and ``kind``. No pickle."""

    from safetensors.numpy import save_file

    if not path.endswith(".safetensors"):
        raise ModelFileError(f"{path}: Flax params are written as .safetensors; give a name ending in .safetensors")
    flat = {"/".join(k): np.ascontiguousarray(np.asarray(v, np.float32)) for k, v in _flatten_arrays(params)}
    tmp = f"{path}.tmp-{os.getpid()}"
    save_file(flat, tmp, metadata={"format": PARAMS_FORMAT, "kind": kind})
    os.replace(tmp, path)


def load_flax_params(path: str) -> tuple[dict, str]:
    """(nested params, kind) of a file written by ``save_flax_params``."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(path, "numpy") as f:
            meta = f.metadata() or {}
            flat = {k: f.get_tensor(k) for k in f.keys()}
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


def _flatten_arrays(tree, prefix=()):
    for k, v in tree.items():
        if isinstance(v, Mapping):
            yield from _flatten_arrays(v, prefix + (k,))
        else:
            yield prefix + (k,), v


def convert_torch_to_jax(src: str, kind: str) -> dict:
    """A torch-side file or directory -> Flax params for ``kind`` (checked against the model where the
    kind fixes one: hubert from its config.json, diffloss and fgd from the tensor shapes)."""

    if src.endswith(".safetensors") and os.path.isfile(src):
        from safetensors import safe_open

        try:
            with safe_open(src, "numpy") as f:
                if (f.metadata() or {}).get("format") == PARAMS_FORMAT:
                    raise ModelFileError(f"{src}: already magjax Flax params; to get a torch state_dict use --from jax")
        except ModelFileError:
            raise
        except Exception:  # noqa: BLE001 - unreadable files get read_state_dict's message
            pass
    sd = read_state_dict(src)
    if kind == "hubert":
        config = src if os.path.isdir(src) else os.path.dirname(os.path.abspath(src))
        return hubert_params(sd, HubertConfig.from_json(config))
    if kind == "diffloss":
        return MarDiffLoss(sd).params
    if kind == "fgd":
        return emage_fgd_state(sd)[0]
    return torch_to_flax(sd)


def convert_jax_to_torch(src: str, kind: str) -> dict[str, np.ndarray]:
    """A Flax params file (``save_flax_params``) or a magjax training workdir (its EMA params) -> a torch
    state_dict in the upstream layout of ``kind`` (``net.*`` for a MAR DiffLoss; the head of an MMAG run
    is taken when ``kind`` is diffloss)."""

    if os.path.isdir(src) and not os.path.exists(os.path.join(src, "config.json")):
        # a training workdir; the training machinery (orbax, grain) stays off the HuBERT feature path,
        # which imports this module for its weight readers
        from magjax.train.runs import load_run

        params = jax.tree.map(np.asarray, load_run(src).params)
    else:
        params, stored = load_flax_params(src)
        if kind != "generic" and stored not in (kind, "generic") and not (kind == "diffloss" and stored == "mmag"):
            raise ModelFileError(f"{src}: holds {stored!r} params, not {kind!r}; pass --kind {stored}")
    if kind == "hubert":
        return hubert_state_dict(params)
    if kind == "diffloss":
        head = params.get("head", params)
        if "input_proj" not in head:
            raise ModelFileError(f"{src}: no diffusion head (input_proj) in these params")
        return {"net." + k: v for k, v in flax_to_torch(head).items()}
    if kind == "fgd":
        return emage_fgd_state_dict(params)
    return flax_to_torch(params)


def convert_file(direction: str, kind: str, src: str, dst: str) -> str:
    """``magjax convert``: ``direction`` ``torch`` (a torch state_dict file or transformers directory ->
    Flax params ``.safetensors``) or ``jax`` (Flax params or a training workdir -> a torch state_dict in
    the upstream layout of ``kind``); writes ``dst`` and returns a one-line description of it."""
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ModelFileError(f"{dst}: the output would overwrite the input; give another OUT")
    if direction == "torch":
        params = convert_torch_to_jax(src, kind)
        save_flax_params(params, dst, kind)
        n = sum(int(getattr(v, "size", 1)) for _, v in _flatten_arrays(params))
        return f"{dst}: Flax params ({kind}, {n:,} values) from the torch state_dict {src}"
    if direction != "jax":
        raise ValueError(f"direction must be 'torch' or 'jax', got {direction!r}")
    if not dst.endswith((".safetensors", ".bin", ".pt", ".pth")):
        raise ModelFileError(f"{dst}: give a .safetensors, .bin, .pt or .pth name for the torch state_dict")
    sd = convert_jax_to_torch(src, kind)
    write_state_dict(sd, dst)
    return f"{dst}: torch state_dict ({kind}, {len(sd)} tensors) from {src}"
