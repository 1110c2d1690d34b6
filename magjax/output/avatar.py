"""A humanoid avatar read from a glTF binary or a VRM (0.x or 1.0): its node tree at rest and which node is which
human bone.

Bones are named as VRM 1.0's humanoid (``HUMAN_BONES``). A VRM says which node is which in its extension (VRM 0.x
``extensions.VRM.humanoid.humanBones``, a list; VRM 1.0 ``extensions.VRMC_vrm.humanoid.humanBones``, a dict; VRM 0.x's
thumb names are translated to 1.0's); a plain glTF is matched by node name against ``BONE_MAPS`` (Mixamo's built in,
with or without its ``mixamorig:`` prefix) or a map the caller gives (``{human bone: node name}``). A file that is not
a humanoid (unreadable, no hips, a limb chain missing, a VRM without humanoid bones) is one ``ModelFileError`` line.

The bone names and maps: ``magjax.body.humanoid``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from magjax.body.humanoid import BONE_MAPS, HUMAN_BONES, REQUIRED
from magjax.core.errors import ModelFileError

_VRM0_THUMB = {"ThumbProximal": "ThumbMetacarpal", "ThumbIntermediate": "ThumbProximal", "ThumbDistal": "ThumbDistal"}


@dataclasses.dataclass(frozen=True)
class Avatar:
    """A humanoid's node tree at rest.

    ``names`` [N], ``parents`` [N] (-1: a scene root), ``rest`` [N, 4, 4] local rest matrices (from each node's TRS or
    matrix), ``world`` [N, 4, 4] world rest matrices; ``bones``: {human bone: node index}; ``kind``: "vrm0", "vrm1" or
    "gltf"; ``gltf``: the file (``pygltflib.GLTF2``, its binary blob loaded) the avatar came from.
    """

    names: list
    parents: np.ndarray
    rest: np.ndarray
    world: np.ndarray
    bones: dict
    kind: str
    path: str
    gltf: gl.GLTF2 = dataclasses.field(repr=False)

    def position(self, bone: str) -> np.ndarray:
        """A human bone's world rest position [3]."""
        return self.world[self.bones[bone], :3, 3]

    def order(self) -> list[int]:
        """Node indices, every parent before its children."""
        out, seen = [], set()

        def visit(i):
            if i in seen:
                return
            if self.parents[i] >= 0:
                visit(int(self.parents[i]))
            seen.add(i)
            out.append(i)

        for i in range(len(self.names)):
            visit(i)
        return out


def _local(node: gl.Node) -> np.ndarray:
    if node.matrix:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(node.rotation or [0, 0, 0, 1]).as_matrix() * np.asarray(node.scale or [1, 1, 1])
    m[:3, 3] = node.translation or [0, 0, 0]
    return m


def _vrm_bones(gltf: gl.GLTF2, path: str) -> tuple[str, dict[str, int]] | None:
    ext = gltf.extensions or {}
    if "VRMC_vrm" in ext:
        bones = ((ext["VRMC_vrm"].get("humanoid") or {}).get("humanBones")) or {}
        if not bones:
            raise ModelFileError(f"{path}: a VRM 1.0 without humanoid bones (extensions.VRMC_vrm.humanoid.humanBones); "
                                 "export it from VRoid / UniVRM with its humanoid set")
        return "vrm1", {k: int(v["node"]) for k, v in bones.items() if "node" in v}
    if "VRM" in ext:
        bones = ((ext["VRM"].get("humanoid") or {}).get("humanBones")) or []
        if not bones:
            raise ModelFileError(f"{path}: a VRM 0.x without humanoid bones (extensions.VRM.humanoid.humanBones); "
                                 "export it from VRoid / UniVRM with its humanoid set")
        out = {}
        for b in bones:
            name = b.get("bone", "")
            for old, new in _VRM0_THUMB.items():
                if name.endswith(old):
                    name = name[: -len(old)] + new
            if "node" in b:
                out[name] = int(b["node"])
        return "vrm0", out
    return None


def _matched(names: list, bone_map: dict[str, str]) -> dict[str, int]:
    """Human bones found by node name (a ``namespace:`` prefix, as Mixamo's ``mixamorig:``, ignored)."""
    plain = {re.sub(r"^.*:", "", n or ""): i for i, n in enumerate(names)}
    return {bone: plain[node] for bone, node in bone_map.items() if node in plain}


def read_bone_map(path: str | os.PathLike) -> dict[str, str]:
    """A bone map file: a JSON object ``{human bone: node name}`` (VRM 1.0's bone names, ``HUMAN_BONES``); anything
    else is one ``ModelFileError`` line naming the file."""
    path = os.fspath(path)
    try:
        with open(path) as fh:
            data = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path}: cannot read the bone map ({exc}); give a JSON object {{human bone: node name}}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ModelFileError(f"{path}: a bone map is a JSON object {{human bone: node name}}, e.g. {{\"hips\": \"Pelvis\"}}")
    unknown = sorted(set(data) - set(HUMAN_BONES))
    if unknown:
        raise ModelFileError(f"{path}: unknown human bones {unknown[:5]}; use VRM 1.0's names ({', '.join(HUMAN_BONES[:6])}, ...)")
    return data


def load_avatar(path: str | os.PathLike, bone_map: dict[str, str] | None = None) -> Avatar:
    """The humanoid in the ``.glb`` / ``.vrm`` at ``path`` (module docstring). ``bone_map``: {human bone: node name}
    for a glTF that is neither a VRM nor Mixamo-named."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ModelFileError(f"avatar file not found: {path}")
    if not path.lower().endswith((".glb", ".vrm")):
        raise ModelFileError(f"{path}: an avatar is a .vrm (VRM 0.x / 1.0) or a .glb; export a .gltf as .glb (one file)")
    try:
        gltf = gl.GLTF2().load_binary(path)
        if gltf is None or not gltf.nodes:
            raise ValueError("no nodes")
        if gltf.buffers and gltf.buffers[0].uri is None and len(gltf.binary_blob() or b"") < gltf.buffers[0].byteLength:
            raise ValueError("the binary chunk is shorter than its buffer")
    except Exception as exc:  # pygltflib raises anything on a damaged file
        raise ModelFileError(f"{path}: not a readable glTF binary / VRM ({type(exc).__name__}: {exc}); re-export it") from None
    names = [n.name or f"node_{i}" for i, n in enumerate(gltf.nodes)]
    parents = np.full(len(names), -1)
    for i, n in enumerate(gltf.nodes):
        for c in n.children or []:
            parents[c] = i
    rest = np.stack([_local(n) for n in gltf.nodes])
    world = np.zeros_like(rest)
    done = np.zeros(len(names), bool)

    def resolve(i):
        if not done[i]:
            world[i] = rest[i] if parents[i] < 0 else resolve(parents[i]) @ rest[i]
            done[i] = True
        return world[i]

    for i in range(len(names)):
        resolve(i)
    vrm = _vrm_bones(gltf, path)
    if vrm is not None:
        kind, bones = vrm
    else:
        kind = "gltf"
        maps = [bone_map] if bone_map else list(BONE_MAPS.values())
        bones = max((_matched(names, m) for m in maps), key=len)
    bones = {k: v for k, v in bones.items() if k in HUMAN_BONES and 0 <= v < len(names)}
    missing = [b for b in REQUIRED if b not in bones]
    if missing:
        what = "no hips" if "hips" in missing else "missing " + ", ".join(missing)
        how = ("its VRM humanoid lacks them" if vrm else
               f"name its bones as Mixamo's ({', '.join(sorted(BONE_MAPS['mixamo'].values())[:4])}, ...) or give a bone map")
        raise ModelFileError(f"{path}: not a humanoid ({what}); {how}")
    return Avatar(names, parents, rest, world, bones, kind, path, gltf)
