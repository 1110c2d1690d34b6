"""A glTF document from elsewhere, checked whole before anything uses it: what a careful reader (the Khronos
validator, three.js's GLTFLoader, Blender's importer) refuses, as one ``ModelFileError`` line naming the item.

``check_document`` walks the parts an avatar's use touches and every cross reference between them: object arrays
of the right type and size (``MAX_NODES`` and ``MAX_ITEMS`` cap them), every index in range, the nodes a forest
(one parent each, no cycle, children checked without recursion), every node's TRS or matrix finite with a unit
quaternion and a decomposable matrix, buffer views inside their buffers, buffer 0 the binary chunk and every other
buffer and image either a ``data:`` URI or (images) a buffer view: a ``.glb`` / ``.vrm`` is self-contained, so a URI
naming a file (``/home/me/.ssh/id_rsa``, ``../x.bin``, ``http://...``) is refused and never opened.

``node_matrices`` gives every node's local and world rest matrices, parents first, without recursion.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.core.errors import ModelFileError

#: the most nodes an avatar may have (VRoid exports hold hundreds, with hair and spring bones)
MAX_NODES = 50_000
#: the most items of any other top-level array (meshes, accessors, buffer views, materials, ...)
MAX_ITEMS = 200_000
_ARRAYS = ("nodes", "scenes", "meshes", "skins", "accessors", "bufferViews", "buffers", "images", "textures", "materials",
           "animations", "samplers", "cameras")


def _is_index(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _numbers(v, n: int) -> bool:
    return isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                          and math.isfinite(x) for x in v)


class _Checker:
    def __init__(self, path: str, doc: dict, blob_len: int):
        self.path, self.doc, self.blob_len = path, doc, blob_len
        self.size = {}

    def fail(self, what: str, fix: str = "the file is damaged: re-export it") -> None:
        raise ModelFileError(f"{self.path}: {what}; {fix}")

    def index(self, value, array: str, where: str) -> int:
        if not _is_index(value) or not 0 <= value < self.size[array]:
            self.fail(f"{where} is {show(value)}, not one of the {self.size[array]} {array.strip('_')}")
        return value

    def objects(self, name: str) -> list:
        items = self.doc.get(name, [])
        if not isinstance(items, list) or not all(isinstance(x, dict) for x in items):
            self.fail(f"'{name}' is not a list of objects")
        cap = MAX_NODES if name == "nodes" else MAX_ITEMS
        if len(items) > cap:
            self.fail(f"{len(items)} {name}, over the limit of {cap}", "remove what the character does not need (in Blender: "
                      "File > Clean Up) and export it again")
        return items

    def run(self) -> None:
        arrays = {name: self.objects(name) for name in _ARRAYS}
        self.size = {k: len(v) for k, v in arrays.items()}
        if not arrays["nodes"]:
            self.fail("no nodes", "export the character with its armature")
        self.buffers(arrays["buffers"])
        for i, view in enumerate(arrays["bufferViews"]):
            b = self.index(view.get("buffer"), "buffers", f"bufferViews[{i}].buffer")
            offset, length = view.get("byteOffset", 0), view.get("byteLength")
            if not _is_index(offset) or not _is_index(length) or offset < 0 or length < 1:
                self.fail(f"bufferViews[{i}] has no valid byteOffset / byteLength")
            if offset + length > self.buffer_lengths[b]:
                self.fail(f"bufferViews[{i}] (bytes {offset}..{offset + length}) runs past buffer {b}'s "
                          f"{self.buffer_lengths[b]} bytes")
        for i, acc in enumerate(arrays["accessors"]):
            if "bufferView" in acc:
                self.index(acc["bufferView"], "bufferViews", f"accessors[{i}].bufferView")
        for i, image in enumerate(arrays["images"]):
            if "uri" in image:
                self.uri(image["uri"], f"images[{i}]", "its textures")
            elif "bufferView" in image:
                self.index(image["bufferView"], "bufferViews", f"images[{i}].bufferView")
        for i, mesh in enumerate(arrays["meshes"]):
            prims = mesh.get("primitives")
            if not isinstance(prims, list) or not prims or not all(isinstance(p, dict) for p in prims):
                self.fail(f"meshes[{i}] has no primitives")
            for p in prims:
                targets = p.get("targets", [])
                if not isinstance(targets, list):
                    self.fail(f"meshes[{i}]'s morph targets are not a list")
        for i, skin in enumerate(arrays["skins"]):
            joints = skin.get("joints")
            if not isinstance(joints, list) or not joints:
                self.fail(f"skins[{i}] has no joints")
            for k, j in enumerate(joints):
                self.index(j, "nodes", f"skins[{i}].joints[{k}]")
            if "skeleton" in skin:
                self.index(skin["skeleton"], "nodes", f"skins[{i}].skeleton")
            if "inverseBindMatrices" in skin:
                self.index(skin["inverseBindMatrices"], "accessors", f"skins[{i}].inverseBindMatrices")
        for i, scene in enumerate(arrays["scenes"]):
            nodes = scene.get("nodes", [])
            if not isinstance(nodes, list):
                self.fail(f"scenes[{i}].nodes is not a list")
            for k, n in enumerate(nodes):
                self.index(n, "nodes", f"scenes[{i}].nodes[{k}]")
        if "scene" in self.doc:
            self.index(self.doc["scene"], "scenes", "'scene'")
        for i, anim in enumerate(arrays["animations"]):
            self.animation(i, anim)
        self.nodes(arrays["nodes"])

    def buffers(self, buffers: list) -> None:
        self.buffer_lengths = []
        for i, buf in enumerate(buffers):
            length = buf.get("byteLength")
            if not _is_index(length) or length < 0:
                self.fail(f"buffers[{i}] has no valid byteLength")
            if "uri" in buf:
                self.uri(buf["uri"], f"buffers[{i}]", "its data")
                length = min(length, len(str(buf["uri"])))  # what a data: URI can hold at most
            elif i != 0:
                self.fail(f"buffers[{i}] has no uri (only buffer 0 may be the binary chunk)")
            elif length > self.blob_len:
                self.fail(f"buffer 0 gives {length} bytes but the binary chunk holds {self.blob_len}")
            self.buffer_lengths.append(length)

    def uri(self, uri, where: str, what: str) -> None:
        if not isinstance(uri, str) or not uri.startswith("data:"):
            shown = show(uri)
            self.fail(f"{where} names a file outside it ({shown}): a .glb / .vrm is self-contained, magjax never opens a "
                      "path a file names", f"re-export the character with {what} embedded (glTF Binary)")

    def animation(self, i: int, anim: dict) -> None:
        samplers, channels = anim.get("samplers"), anim.get("channels")
        if not isinstance(samplers, list) or not isinstance(channels, list) or \
                not all(isinstance(x, dict) for x in samplers + channels):
            self.fail(f"animations[{i}] has no samplers or channels")
        for k, s in enumerate(samplers):
            self.index(s.get("input"), "accessors", f"animations[{i}].samplers[{k}].input")
            self.index(s.get("output"), "accessors", f"animations[{i}].samplers[{k}].output")
        self.size["_samplers of the animation"] = len(samplers)
        for k, c in enumerate(channels):
            self.index(c.get("sampler"), "_samplers of the animation", f"animations[{i}].channels[{k}].sampler")
            target = c.get("target")
            if (not isinstance(target, dict) or target.get("path") not in ("translation", "rotation", "scale", "weights")) and not (
                    isinstance(target, dict) and "extensions" in target):
                self.fail(f"animations[{i}].channels[{k}] has no valid target")
            if isinstance(target, dict) and "node" in target:
                self.index(target["node"], "nodes", f"animations[{i}].channels[{k}].target.node")

    def nodes(self, nodes: list) -> None:
        parents = np.full(len(nodes), -1)
        for i, node in enumerate(nodes):
            name = _node_name(node, i)
            children = node.get("children", [])
            if not isinstance(children, list):
                self.fail(f"node {name}'s children are not a list")
            for c in children:
                self.index(c, "nodes", f"a child of node {name}")
                if c == i or parents[c] >= 0:
                    self.fail(f"node {_node_name(nodes[c], c)} has two parents "
                              f"({_node_name(nodes[int(parents[c])], int(parents[c])) if parents[c] >= 0 else name} "
                              f"and {name}): the nodes must form a tree")
                parents[c] = i
            for key in ("mesh", "skin", "camera"):
                if key in node:
                    self.index(node[key], {"mesh": "meshes", "skin": "skins", "camera": "cameras"}[key], f"node {name}'s {key}")
            if "matrix" in node:
                if not _numbers(node["matrix"], 16):
                    self.fail(f"node {name}'s matrix is not 16 finite numbers")
                m = np.asarray(node["matrix"], np.float64).reshape(4, 4).T
                if np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-6:
                    self.fail(f"node {name}'s matrix is not an affine transform (its last row is not 0 0 0 1)")
                scale = np.linalg.norm(m[:3, :3], axis=0)
                if scale.min() > 0:
                    r = m[:3, :3] / scale
                    if np.abs(r.T @ r - np.eye(3)).max() > 1e-3:
                        self.fail(f"node {name}'s matrix has shear: glTF nodes are translation, rotation and scale")
            for key, n in (("translation", 3), ("rotation", 4), ("scale", 3)):
                if key in node and not _numbers(node[key], n):
                    self.fail(f"node {name}'s {key} is not {n} finite numbers")
            if "rotation" in node and abs(float(np.linalg.norm(node["rotation"])) - 1) > 1e-2:
                self.fail(f"node {name}'s rotation quaternion has length {np.linalg.norm(node['rotation']):.3g}, not 1")
        # a forest: every node reached from a root, in an order where parents come first (a cycle is never reached)
        order = node_order(parents, [list(n.get("children", [])) for n in nodes])
        if len(order) != len(nodes):
            stuck = sorted(set(range(len(nodes))) - set(order))[0]
            self.fail(f"node {_node_name(nodes[stuck], stuck)} is in a cycle of parents: the nodes must form a tree")
        self.parents, self.order = parents, order


def node_order(parents: np.ndarray, children: list[list[int]]) -> list[int]:
    """Node indices, every parent before its children (breadth first from the roots; nodes on a cycle left out)."""
    order = [i for i in range(len(parents)) if parents[i] < 0]
    k = 0
    while k < len(order):
        order.extend(children[order[k]])
        k += 1
    return order


def _node_name(node: dict, i: int) -> str:
    name = node.get("name")
    return f"{i} ({show(name)})" if isinstance(name, str) and name else str(i)


def show(value) -> str:
    """``repr(value)``, cut to 60 characters (a file's value quoted in an error line)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_document(path: str, document: dict, blob_len: int) -> tuple[np.ndarray, list[int]]:
    """Check a glTF ``document`` whose binary chunk holds ``blob_len`` bytes (module docstring); returns (parents [N],
    -1 for a root; node indices, parents first)."""
    checker = _Checker(path, document, blob_len)
    checker.run()
    return checker.parents, checker.order


def node_matrices(nodes: list, parents: np.ndarray, order: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(local [N, 4, 4], world [N, 4, 4]) rest matrices of checked nodes (each its ``matrix``, or T R S with the
    quaternion normalised), composed in ``order`` (parents first)."""
    n = len(nodes)
    quat = np.asarray([nd.get("rotation", (0, 0, 0, 1)) for nd in nodes], np.float64).reshape(n, 4)
    scale = np.asarray([nd.get("scale", (1, 1, 1)) for nd in nodes], np.float64).reshape(n, 3)
    local = np.tile(np.eye(4), (n, 1, 1))
    local[:, :3, :3] = Rotation.from_quat(quat / np.linalg.norm(quat, axis=1, keepdims=True)).as_matrix() * scale[:, None]
    local[:, :3, 3] = np.asarray([nd.get("translation", (0, 0, 0)) for nd in nodes], np.float64).reshape(n, 3)
    for i, nd in enumerate(nodes):
        if "matrix" in nd:
            local[i] = np.asarray(nd["matrix"], np.float64).reshape(4, 4).T
    world = np.empty_like(local)
    for i in order:
        p = parents[i]
        world[i] = local[i] if p < 0 else world[p] @ local[i]
    return local, world
