"""``magjax convert``: upstream torch state_dicts <-> magjax Flax params files, each model's mapping."""

from __future__ import annotations

import os

import jax
import numpy as np
from safetensors import safe_open

from magjax.core.errors import ModelFileError
from magjax.core.weights import (
    PARAMS_FORMAT,
    flatten_arrays,
    flax_to_torch,
    load_flax_params,
    read_state_dict,
    save_flax_params,
    torch_to_flax,
    write_state_dict,
)
from magjax.models.diffloss import MarDiffLoss
from magjax.models.fgd_encoder import emage_fgd_state, emage_fgd_state_dict
from magjax.models.hubert import HubertConfig, hubert_params, hubert_state_dict
from magjax.train.runs import load_run

KINDS = ("hubert", "diffloss", "fgd", "vae", "mmag", "generic")


def convert_torch_to_jax(src: str, kind: str) -> dict:
    """A torch-side file or directory -> Flax params for ``kind`` (checked against the model where the
    kind fixes one: hubert from its config.json, diffloss and fgd from the tensor shapes)."""

    if src.endswith(".safetensors") and os.path.isfile(src):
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
        # a training workdir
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
        n = sum(int(getattr(v, "size", 1)) for _, v in flatten_arrays(params))
        return f"{dst}: Flax params ({kind}, {n:,} values) from the torch state_dict {src}"
    if direction != "jax":
        raise ValueError(f"direction must be 'torch' or 'jax', got {direction!r}")
    if not dst.endswith((".safetensors", ".bin", ".pt", ".pth")):
        raise ModelFileError(f"{dst}: give a .safetensors, .bin, .pt or .pth name for the torch state_dict")
    sd = convert_jax_to_torch(src, kind)
    write_state_dict(sd, dst)
    return f"{dst}: torch state_dict ({kind}, {len(sd)} tensors) from {src}"
