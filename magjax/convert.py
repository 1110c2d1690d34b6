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

import re
from typing import Mapping

import numpy as np

from magjax.errors import ModelFileError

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
        import jax

        from magjax.models.diffloss import DiffLossConfig, SimpleMLPAdaLN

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
    import jax

    from magjax.body.skeleton import PARENTS
    from magjax.models.fgd_encoder import FGDAutoencoder, FGDConfig, encoder_topology

    parents = tuple(int(p) for p in (PARENTS if parents is None else parents))
    sd = {(k[len("module."):] if k.startswith("module.") else k): (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v))
          for k, v in state_dict.items()}
    if "encoder.layers.0.0.residual.0.weight" not in sd:
        raise ModelFileError("not an EMAGE FGD evaluator (VAESKConv) state_dict: no 'encoder.layers.0.0.residual.0.weight'")
    layers = len({k.split(".")[2] for k in sd if k.startswith("encoder.layers.")})
    length = int(np.shape(sd["fc_mu.weight"])[0])
    in_dim = int(np.shape(sd["encoder.layers.0.0.residual.0.weight"])[1])
    grow, base = [], in_dim // len(parents)
    for i in range(layers):
        c_out = np.shape(sd[f"encoder.layers.{i}.0.residual.0.weight"])[0]
        c_in = np.shape(sd[f"encoder.layers.{i}.0.residual.0.weight"])[1]
        grow.append(int(round(c_out / c_in)))
    cfg = FGDConfig(in_dim=in_dim, length=length, layers=layers, grow=tuple(grow), channel_base=base)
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
    expected = jax.eval_shape(model.init, jax.random.key(0), np.zeros((1, cfg.window, in_dim), np.float32))["params"]
    return torch_to_flax(sd, expected=expected, strip_prefix=""), cfg


def emage_fgd_encoder(state_dict: Mapping, parents=None):
    """EMAGE's FGD evaluator as a callable: ``f(rot6d [B, T, 330]) -> features [B, T/16, 240]`` (jitted;
    T a multiple of 16; EMAGE feeds whole test sequences cut to a multiple of 32)."""
    import jax

    from magjax.models.fgd_encoder import FGDAutoencoder

    params, cfg = emage_fgd_state(state_dict, parents)
    model = FGDAutoencoder(cfg, tuple(int(p) for p in parents) if parents is not None else FGDAutoencoder.parents)
    apply = jax.jit(lambda p, x: model.apply({"params": p}, x, method=FGDAutoencoder.encode))
    f = lambda rot6d: apply(params, rot6d)
    f.params, f.config = params, cfg
    return f
