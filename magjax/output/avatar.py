"""A humanoid avatar read from a glTF binary, a VRM (0.x or 1.0) or a ``.gltf`` with its files beside it: its node
tree at rest and which node is which human bone, checked whole before anything uses it.

Bones are named as VRM 1.0's humanoid (``HUMAN_BONES``). A VRM says which node is which in its extension (VRM 0.x
``extensions.VRM.humanoid.humanBones``, a list; VRM 1.0 ``extensions.VRMC_vrm.humanoid.humanBones``, a dict; VRM 0.x's
thumb names are translated to 1.0's); a plain glTF is matched by node name against ``BONE_MAPS`` (Mixamo's built in,
with or without its ``mixamorig:`` prefix) or a map the caller gives (``{human bone: node name}``).

The file may come from anyone (VRoid Hub, Mixamo, Sketchfab, a mail), so ``load_avatar`` reads it within limits
(``magjax.output.glb.read_glb``: a size cap, a damaged container refused; a ``.gltf``'s files from its own folder
only, packed into one binary chunk: ``magjax.output.gltf_folder``), checks the whole document
(``magjax.output.gltf_checks``: every index, the node tree, finite transforms, no URI naming a file: nothing it names
is ever opened), checks the VRM extension's entries by type, and checks what the retargeting relies on: every mapped
bone under the hips and on a node of its own, bones of non-zero length, a hip frame and a hip height, the nodes from the
scene root to every mapped bone with non-zero, unmirrored scales. Anything else is one ``ModelFileError`` line naming
the node and what is wrong. What the motion moves is the mapped bones (``Avatar.moving``) and the nodes above them
(``Avatar.chain``): the work of retargeting grows with those, not with the file's hair and spring-bone nodes.

The bone names and maps: ``magjax.body.humanoid``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re

import numpy as np

from magjax.body.humanoid import BONE_MAPS, HUMAN_BONES, REQUIRED, bone_children
from magjax.core.errors import ModelFileError
from magjax.output.glb import read_glb
from magjax.output.gltf_checks import check_document, node_matrices, show
from magjax.output.gltf_folder import read_gltf

#: the largest avatar file read by default (``load_avatar(max_bytes=...)``; the server passes its upload limit)
MAX_AVATAR_BYTES = 512 * 2**20
#: the largest bone-map file (a map of every human bone is a few KB)
MAX_BONE_MAP_BYTES = 2**20
_VRM0_THUMB = {"ThumbProximal": "ThumbMetacarpal", "ThumbIntermediate": "ThumbProximal", "ThumbDistal": "ThumbDistal"}
_VRM0_PRESETS = {"a": "aa", "i": "ih", "u": "ou", "e": "ee", "o": "oh", "blink": "blink"}
#: the human bones a humanoid stands on (its ground: the lowest of them at rest)
FEET = ("leftFoot", "rightFoot", "leftToes", "rightToes")


@dataclasses.dataclass(frozen=True)
class Avatar:
    """A humanoid's node tree at rest, checked (module docstring).

    ``names`` [N], ``parents`` [N] (-1: a scene root), ``rest`` [N, 4, 4] local rest matrices (from each node's TRS or
    matrix), ``world`` [N, 4, 4] world rest matrices; ``order``: node indices, parents first; ``bones``: {human bone:
    node index}; ``kind``: "vrm0", "vrm1" or "gltf"; ``path``: the file; ``chain``: the mapped bones' nodes and their
    ancestors, parents first; ``moving``: the mapped bones' nodes in that order (what a motion rotates);
    ``expressions``: {VRM expression preset: ((mesh, morph target, weight 0..1), ...)} (empty for a plain glTF);
    ``document`` and ``blob``: the file's glTF JSON (a dict) and binary chunk.
    """

    names: list
    parents: np.ndarray
    rest: np.ndarray
    world: np.ndarray
    order: tuple
    bones: dict
    kind: str
    path: str
    chain: tuple
    moving: tuple
    expressions: dict = dataclasses.field(repr=False)
    document: dict = dataclasses.field(repr=False)
    blob: bytes = dataclasses.field(repr=False)

    def position(self, bone: str) -> np.ndarray:
        """A human bone's world rest position [3]."""
        return self.world[self.bones[bone], :3, 3]


class _Extension:
    """Typed reads of a VRM extension, each wrong type one line naming the entry."""

    def __init__(self, path: str):
        self.path = path

    def get(self, obj: dict, key: str, kind: type, where: str, default=None):
        """``obj[key]`` (or ``default``), of ``kind``."""
        return self.expect(obj.get(key, default), kind, f"{where}.{key}")

    def expect(self, value, kind: type, where: str):
        """``value``, of ``kind`` (float: any finite number)."""
        ok = _number(value) if kind is float else isinstance(value, kind) and not (kind is int and isinstance(value, bool))
        if not ok:
            raise ModelFileError(f"{self.path}: {where} is {show(value)}, not {_KIND_NAMES[kind]}; "
                                 "the VRM is damaged: export it again from VRoid / UniVRM")
        return float(value) if kind is float else value


_KIND_NAMES = {dict: "an object", list: "a list", int: "a node index", str: "a name", float: "a number"}


def _vrm_bones(doc: dict, path: str, n_nodes: int) -> tuple[str, dict[str, int]] | None:
    ext = doc.get("extensions", {})
    if not isinstance(ext, dict):
        raise ModelFileError(f"{path}: 'extensions' is {show(ext)}, not an object; the file is damaged: re-export it")
    x = _Extension(path)
    if "VRMC_vrm" in ext:
        vrm = x.get(ext, "VRMC_vrm", dict, "extensions")
        humanoid = x.get(vrm, "humanoid", dict, "extensions.VRMC_vrm", {})
        entries = x.get(humanoid, "humanBones", dict, "extensions.VRMC_vrm.humanoid", {})
        if not entries:
            raise ModelFileError(f"{path}: a VRM 1.0 without humanoid bones (extensions.VRMC_vrm.humanoid.humanBones); "
                                 "export it from VRoid / UniVRM with its humanoid set")
        where = "extensions.VRMC_vrm.humanoid.humanBones"
        pairs = [(name, x.get(x.get(entries, name, dict, where), "node", int, f"{where}.{name}")) for name in entries]
        kind = "vrm1"
    elif "VRM" in ext:
        vrm = x.get(ext, "VRM", dict, "extensions")
        humanoid = x.get(vrm, "humanoid", dict, "extensions.VRM", {})
        entries = x.get(humanoid, "humanBones", list, "extensions.VRM.humanoid", [])
        if not entries:
            raise ModelFileError(f"{path}: a VRM 0.x without humanoid bones (extensions.VRM.humanoid.humanBones); "
                                 "export it from VRoid / UniVRM with its humanoid set")
        pairs = []
        for k, entry in enumerate(entries):
            where = f"extensions.VRM.humanoid.humanBones[{k}]"
            x.expect(entry, dict, where)
            name = x.get(entry, "bone", str, where)
            for old, new in _VRM0_THUMB.items():
                if name.endswith(old):
                    name = name[: -len(old)] + new
            if "node" in entry:
                pairs.append((name, x.get(entry, "node", int, where)))
        kind = "vrm0"
    else:
        return None
    bones = {}
    for name, node in pairs:
        if not 0 <= node < n_nodes:
            raise ModelFileError(f"{path}: the VRM's human bone {name!r} is node {node}, not one of the file's {n_nodes} "
                                 "nodes; the VRM is damaged: export it again")
        if name in HUMAN_BONES:
            bones[name] = node
    return kind, bones


def _expressions(doc: dict, kind: str, path: str) -> dict[str, tuple]:
    """{VRM expression: ((mesh, morph target, weight 0..1), ...)} of a VRM's presets, each bind checked."""
    x, ext = _Extension(path), doc.get("extensions", {})
    nodes, meshes = doc.get("nodes", []), doc.get("meshes", [])

    def target_of(mesh: int, index: int, where: str) -> tuple[int, int]:
        n_targets = len(meshes[mesh]["primitives"][0].get("targets", []))
        if not 0 <= index < n_targets:
            raise ModelFileError(f"{path}: {where} binds morph target {index} of mesh {mesh}, which has {n_targets}; "
                                 "the VRM is damaged: export it again")
        return mesh, index

    out: dict[str, list] = {}
    if kind == "vrm1":
        where = "extensions.VRMC_vrm.expressions"
        expressions = x.get(ext["VRMC_vrm"], "expressions", dict, "extensions.VRMC_vrm", {})
        for name, e in x.get(expressions, "preset", dict, where, {}).items():
            e = x.expect(e, dict, f"{where}.preset.{name}")
            for k, b in enumerate(x.get(e, "morphTargetBinds", list, f"{where}.preset.{name}", [])):
                at = f"{where}.preset.{name}.morphTargetBinds[{k}]"
                b = x.expect(b, dict, at)
                node = x.get(b, "node", int, at)
                if not 0 <= node < len(nodes) or "mesh" not in nodes[node]:
                    raise ModelFileError(f"{path}: {at} names node {node}, not a node with a mesh; the VRM is damaged: export it again")
                mesh, index = target_of(nodes[node]["mesh"], x.get(b, "index", int, at), at)
                weight = x.get(b, "weight", float, at, 1.0)
                out.setdefault(name, []).append((mesh, index, float(np.clip(weight, 0, 1))))
    elif kind == "vrm0":
        where = "extensions.VRM.blendShapeMaster"
        master = x.get(ext["VRM"], "blendShapeMaster", dict, "extensions.VRM", {})
        for g_at, g in enumerate(x.get(master, "blendShapeGroups", list, where, [])):
            at_g = f"{where}.blendShapeGroups[{g_at}]"
            g = x.expect(g, dict, at_g)
            preset = g.get("presetName")
            name = _VRM0_PRESETS.get(preset) if isinstance(preset, str) else None
            for k, b in enumerate(x.get(g, "binds", list, at_g, [])):
                at = f"{at_g}.binds[{k}]"
                b = x.expect(b, dict, at)
                mesh = x.get(b, "mesh", int, at)
                if not 0 <= mesh < len(meshes):
                    raise ModelFileError(f"{path}: {at} names mesh {mesh}, not one of the file's {len(meshes)}; "
                                         "the VRM is damaged: export it again")
                mesh, index = target_of(mesh, x.get(b, "index", int, at), at)
                weight = x.get(b, "weight", float, at, 100.0)
                if name is not None:
                    out.setdefault(name, []).append((mesh, index, float(np.clip(weight / 100, 0, 1))))
    return {k: tuple(v) for k, v in out.items()}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _matched(names: list, bone_map: dict[str, str]) -> dict[str, int]:
    """Human bones found by node name (a ``namespace:`` prefix, as Mixamo's ``mixamorig:``, ignored; the first node of
    a name)."""
    plain: dict[str, int] = {}
    for i, n in enumerate(names):
        plain.setdefault(re.sub(r"^.*:", "", n), i)
    return {bone: plain[node] for bone, node in bone_map.items() if node in plain}


def read_bone_map(path: str | os.PathLike) -> dict[str, str]:
    """A bone map file: a JSON object ``{human bone: node name}`` (VRM 1.0's bone names, ``HUMAN_BONES``; at most
    ``MAX_BONE_MAP_BYTES``); anything else is one ``ModelFileError`` line naming the file."""
    path = os.fspath(path)
    try:
        if os.path.getsize(path) > MAX_BONE_MAP_BYTES:
            raise ModelFileError(f"{path}: {os.path.getsize(path) / 2**20:.1f} MB is not a bone map (a map of every human "
                                 "bone is a few KB); give a JSON object {human bone: node name}")
        with open(path, "rb") as fh:
            data = json.loads(fh.read().decode("utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ModelFileError(f"{path}: cannot read the bone map ({type(exc).__name__}: {str(exc)[:80]}); "
                             "give a JSON object {human bone: node name}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise ModelFileError(f"{path}: a bone map is a JSON object {{human bone: node name}}, e.g. {{\"hips\": \"Pelvis\"}}")
    unknown = sorted(set(data) - set(HUMAN_BONES))
    if unknown:
        raise ModelFileError(f"{path}: unknown human bones {unknown[:5]}; use VRM 1.0's names ({', '.join(HUMAN_BONES[:6])}, ...)")
    return data


def _check_humanoid(path: str, names: list, parents: np.ndarray, order: list, rest: np.ndarray, world: np.ndarray,
                    bones: dict[str, int]) -> tuple[tuple, tuple]:
    """The retargeting's preconditions (module docstring); returns (chain, moving), parents first."""
    def node(i: int) -> str:
        return f"node {i} ({names[i]!r})"

    by_node: dict[int, str] = {}
    for bone, i in bones.items():
        if i in by_node:
            raise ModelFileError(f"{path}: human bones {by_node[i]!r} and {bone!r} are both {node(i)}; each human bone "
                                 "is a node of its own: fix the VRM humanoid or the bone map")
        by_node[i] = bone
    below = np.zeros(len(names), bool)
    hips = bones["hips"]
    for i in order:
        below[i] = i == hips or (parents[i] >= 0 and below[parents[i]])
    for bone, i in bones.items():
        if not below[i]:
            raise ModelFileError(f"{path}: human bone {bone!r} ({node(i)}) is not under the hips ({node(hips)}); "
                                 "a humanoid's bones hang from its hips: fix the VRM humanoid or the bone map")
    chain = set()
    for i in bones.values():
        while i >= 0 and i not in chain:
            chain.add(i)
            i = int(parents[i])
    chain_order = tuple(i for i in order if i in chain)
    for i in chain_order:
        m = rest[i, :3, :3]
        scale = np.linalg.norm(m, axis=0)
        if not np.isfinite(world[i]).all() or np.abs(world[i, :3, 3]).max() > 1e6:
            raise ModelFileError(f"{path}: {node(i)} is placed at {show(world[i, :3, 3].tolist())}, not in the scene; "
                                 "fix its translation and scale and export it again")
        if scale.min() < 1e-6 * max(scale.max(), 1e-30) or scale.max() < 1e-8:
            raise ModelFileError(f"{path}: {node(i)} has a zero scale ({show(scale.round(9).tolist())}); the bones it "
                                 "carries cannot turn: apply its scale (in Blender: Ctrl+A > Scale) and export it again")
        if np.linalg.det(m) < 0:
            raise ModelFileError(f"{path}: {node(i)} is mirrored (a negative scale); the bones it carries would turn the "
                                 "wrong way: apply its scale (in Blender: Ctrl+A > Scale) and export it again")
    pos = {b: world[i, :3, 3] for b, i in bones.items()}
    extent = float(np.ptp(np.stack(list(pos.values())), axis=0).max())
    if not extent > 0:
        raise ModelFileError(f"{path}: every human bone is at one point; the armature is collapsed: export it at its rest pose")
    tiny = 1e-6 * extent
    for bone, kid in bone_children(bones).items():
        if np.linalg.norm(pos[kid] - pos[bone]) < tiny:
            raise ModelFileError(f"{path}: human bones {bone!r} ({node(bones[bone])}) and {kid!r} ({node(bones[kid])}) "
                                 "are at one point: the bone has no direction to follow; export the armature at its rest pose")
    legs, spine = pos["leftUpperLeg"] - pos["rightUpperLeg"], pos["spine"] - pos["hips"]
    if min(np.linalg.norm(legs), np.linalg.norm(spine)) < tiny or \
            np.linalg.norm(np.cross(legs, spine)) < 1e-3 * np.linalg.norm(legs) * np.linalg.norm(spine):
        raise ModelFileError(f"{path}: the hips have no frame (the upper legs side by side and the spine above the hips "
                             "are at one point or in one line); export the armature at its rest pose")
    if pos["hips"][1] - min(pos[b][1] for b in FEET if b in bones) < tiny:
        raise ModelFileError(f"{path}: the hips are not above the feet (Y up, glTF's axes); export the character standing, "
                             "Y up")
    moving = tuple(i for i in chain_order if i in by_node)
    return chain_order, moving


def load_avatar(path: str | os.PathLike, bone_map: dict[str, str] | None = None, *,
                max_bytes: int = MAX_AVATAR_BYTES) -> Avatar:
    """The humanoid in the ``.glb`` / ``.vrm`` / ``.gltf`` (its files read from its folder only:
    ``magjax.output.gltf_folder``) at ``path`` (module docstring), checked whole. ``bone_map``: {human
    bone: node name} for a glTF that is neither a VRM nor Mixamo-named; ``max_bytes``: the largest file read."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelFileError(f"avatar file not found: {path}")
    if not path.lower().endswith((".glb", ".vrm", ".gltf")):
        raise ModelFileError(f"{path}: an avatar is a .vrm (VRM 0.x / 1.0), a .glb or a .gltf (glTF 2.0); export it as one of them")
    glb = read_gltf(path, max_bytes) if path.lower().endswith(".gltf") else read_glb(path, max_bytes)
    doc = glb.document
    parents, order = check_document(path, doc, len(glb.blob))
    nodes = doc["nodes"]
    names = [n["name"] if isinstance(n.get("name"), str) and n["name"] else f"node_{i}" for i, n in enumerate(nodes)]
    rest, world = node_matrices(nodes, parents, order)
    vrm = _vrm_bones(doc, path, len(nodes))
    if vrm is not None:
        kind, bones = vrm
    else:
        kind = "gltf"
        maps = [bone_map] if bone_map else list(BONE_MAPS.values())
        bones = max((_matched(names, m) for m in maps), key=len)
    missing = [b for b in REQUIRED if b not in bones]
    if missing:
        what = "no hips" if "hips" in missing else "missing " + ", ".join(missing)
        how = ("its VRM humanoid lacks them" if vrm else
               f"name its bones as Mixamo's ({', '.join(sorted(BONE_MAPS['mixamo'].values())[:4])}, ...) or give a bone map")
        raise ModelFileError(f"{path}: not a humanoid ({what}); {how}")
    chain, moving = _check_humanoid(path, names, parents, order, rest, world, bones)
    expressions = _expressions(doc, kind, path)
    return Avatar(names, parents, rest, world, tuple(order), bones, kind, path, chain, moving, expressions, doc, glb.blob)
