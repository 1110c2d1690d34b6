"""``magjax export --format glb``: a BEAT2-format motion as binary glTF 2.0 — the 55-joint SMPL-X skeleton as a skinned
armature and the motion as a glTF animation (30 fps, metres, Y up: SMPL-X's own axes; the body faces +Z, glTF's front).

Built with ``pygltflib``: a maintained pure-Python model of the whole glTF 2.0 schema (skins, animations, morph
targets) with no native dependencies; trimesh, the other candidate, writes meshes but neither skins nor animations. The
file itself is written by ``magjax.output.glb.write_glb`` from the document and magjax's own bytes, and files are read
back by ``magjax.output.glb.read_glb`` (within limits, checked): pygltflib's own GLB reading and writing would open any
file a buffer's ``uri`` names. An avatar (``animate_avatar``) is edited as its checked JSON document, never re-parsed.

Layout. A root node ``magjax`` holds the armature (one node per joint, named as ``magjax.body.skeleton.JOINT_NAMES``, each at
its rest offset from its parent: the built-in skeleton, or an SMPL-X model file, shaped by the motion's betas); the
skinned mesh ``body`` is the other root. The mesh is SMPL-X's own when a model file is given (its linear-blend weights, four largest per
vertex), else a figure of octahedral bones, each bound rigidly to its parent joint. The animation ``motion`` keys every joint's
local rotation at every frame (``poses`` with SMPL-X's hand mean added, as ``smplx`` does by default: the glTF pose is
the model's) and the pelvis' translation (``trans`` + its rest position), linear interpolation (slerp for rotations).

``glb_joint_positions`` evaluates a written file by glTF's own rules (node TRS, the animation's keys): the tests hold it
against magjax's forward kinematics.
"""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from magjax.body import resolve_body_model
from magjax.body.mesh import SmplxMesh, load_smplx_mesh
from magjax.body.skeleton import JOINT_NAMES, PARENTS
from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.output.avatar import MAX_AVATAR_BYTES, load_avatar
from magjax.output.expressions import vrm_expressions
from magjax.output.glb import Glb, accessor_array, read_glb, write_glb
from magjax.output.gltf_checks import check_document, node_matrices
from magjax.output.retarget import retarget
from magjax.readers.beat2 import load_motion

N_JOINTS = len(JOINT_NAMES)
EXPRESSION_NAMES = [f"expression_{e:03d}" for e in range(100)]  # the morph targets' names (the mesh's extras)
_FLOAT, _USHORT, _UINT = 5126, 5123, 5125
_ARRAY, _ELEMENTS = 34962, 34963


class _Buffer:
    """One binary buffer of 4-byte-aligned views, and the accessors on them."""

    def __init__(self, gltf: gl.GLTF2):
        self.gltf, self.data = gltf, bytearray()

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        self.data += array.tobytes()
        self.gltf.bufferViews.append(gl.BufferView(buffer=0, byteOffset=offset, byteLength=array.nbytes, target=target))
        flat = array.reshape(len(array), -1)
        acc = gl.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=len(array), type=kind)
        if bounds:
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _bone_figure(rest: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Octahedral bones from each joint to each child (parent-bound), a small one at the leaves:
    (vertices [V, 3], triangles [F, 3], joint of each vertex [V])."""
    verts, faces, joints = [], [], []
    for j in range(1, N_JOINTS):
        p = PARENTS[j]
        base, tip = rest[p], rest[j]
        axis = tip - base
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            continue
        d = axis / length
        u = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        w = min(0.1 * length, 0.02)
        ring = [base + 0.2 * axis + w * (np.cos(a) * u + np.sin(a) * v) for a in np.arange(4) * np.pi / 2]
        k = len(verts)
        verts += [base, tip, *ring]
        joints += [p] * 6
        for i in range(4):
            a, b = k + 2 + i, k + 2 + (i + 1) % 4
            faces += [(k, b, a), (k + 1, a, b)]
    return np.asarray(verts, np.float32), np.asarray(faces, np.uint32), np.asarray(joints)


def _continuous(quats: np.ndarray) -> np.ndarray:
    """[T, J, 4] quaternions with each key on the same hemisphere as the one before (slerp takes the short way)."""
    out = quats.copy()
    for t in range(1, len(out)):
        flip = np.sum(out[t] * out[t - 1], axis=-1) < 0
        out[t, flip] *= -1
    return out


def motion_to_gltf(motion, body, *, mesh: SmplxMesh | None = None, flat_hand_mean: bool = False) -> gl.GLTF2:
    """A ``pygltflib.GLTF2`` of ``motion`` (``magjax.readers.beat2.Motion``) on ``body``'s skeleton. ``mesh``: an
    SMPL-X model's (shaped by the motion's betas, skinned by its blend weights, its expression blend shapes as
    morph targets ``expression_000``.. keyed by ``motion.expressions``), or None for the bone figure."""
    rest = np.asarray(body.shaped_joints(motion.betas), np.float64)
    poses = np.asarray(motion.poses, np.float64).reshape(-1, N_JOINTS, 3).copy()
    if not flat_hand_mean:
        poses[:, 25:] += np.asarray(body.hand_mean, np.float64).reshape(30, 3)
    n = len(poses)
    if n < 1:
        raise DataError("the motion has no frames: nothing to export")
    gltf = gl.GLTF2(asset=gl.Asset(generator="magjax", version="2.0"))
    buf = _Buffer(gltf)
    children = {j: [c for c in range(1, N_JOINTS) if PARENTS[c] == j] for j in range(N_JOINTS)}
    for j in range(N_JOINTS):
        offset = rest[j] if j == 0 else rest[j] - rest[PARENTS[j]]
        gltf.nodes.append(gl.Node(name=JOINT_NAMES[j], translation=[float(x) for x in offset], children=children[j] or []))
    if mesh is None:
        verts, faces, bound = _bone_figure(rest)
        joints = np.zeros((len(verts), 4), np.uint16)
        joints[:, 0] = bound
        weights = np.zeros((len(verts), 4), np.float32)
        weights[:, 0] = 1.0
    else:
        verts, faces, lbs = mesh.shaped(motion.betas), mesh.triangles, mesh.weights
        top = np.argsort(-lbs, axis=1)[:, :4]
        weights = np.take_along_axis(lbs, top, axis=1).astype(np.float32)
        weights /= weights.sum(1, keepdims=True)
        joints = np.where(weights > 0, top, 0).astype(np.uint16)  # an unused influence names joint 0 (glTF)
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    attrs = gl.Attributes(POSITION=buf.add(np.asarray(verts, np.float32), "VEC3", _FLOAT, _ARRAY, bounds=True),
                          JOINTS_0=buf.add(joints, "VEC4", _USHORT, _ARRAY),
                          WEIGHTS_0=buf.add(weights, "VEC4", _FLOAT, _ARRAY))
    n_expr = 0 if mesh is None or not np.any(motion.expressions) else min(mesh.expr_dirs.shape[-1], np.shape(motion.expressions)[-1])
    targets = [gl.Attributes(POSITION=buf.add(mesh.expr_dirs[..., e].astype(np.float32), "VEC3", _FLOAT, _ARRAY, bounds=True))
               for e in range(n_expr)]
    indices = buf.add(np.asarray(faces, np.uint32).reshape(-1), "SCALAR", _UINT, _ELEMENTS)
    gltf.materials.append(gl.Material(name="body", doubleSided=True, pbrMetallicRoughness=gl.PbrMetallicRoughness(
        baseColorFactor=[0.55, 0.6, 0.7, 1.0], metallicFactor=0.0, roughnessFactor=0.8)))
    gltf.meshes.append(gl.Mesh(name="body", primitives=[gl.Primitive(attributes=attrs, indices=indices, material=0,
                                                                     targets=targets or None)],
                               weights=[0.0] * n_expr or None, extras={"targetNames": EXPRESSION_NAMES[:n_expr]} if n_expr else {}))
    # the bind pose: every joint unrotated at its rest position (the mesh's vertices are there)
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (N_JOINTS, 1, 1))
    inverse_bind[:, :3, 3] = -rest
    gltf.skins.append(gl.Skin(name="smplx", joints=list(range(N_JOINTS)), skeleton=0,
                              inverseBindMatrices=buf.add(inverse_bind.transpose(0, 2, 1).reshape(N_JOINTS, 16), "MAT4", _FLOAT)))
    gltf.nodes.append(gl.Node(name="body", mesh=0, skin=0))  # a root node: glTF skins ignore a mesh node's parents
    gltf.nodes.append(gl.Node(name="magjax", children=[0]))
    gltf.scenes.append(gl.Scene(name="magjax", nodes=[N_JOINTS + 1, N_JOINTS]))
    gltf.scene = 0
    # the motion
    times = buf.add((np.arange(n) / float(motion.fps or FPS)).astype(np.float32), "SCALAR", _FLOAT, bounds=True)
    quats = _continuous(Rotation.from_rotvec(poses.reshape(-1, 3)).as_quat().reshape(n, N_JOINTS, 4))  # x, y, z, w
    samplers, channels = [], []
    for j in range(N_JOINTS):
        samplers.append(gl.AnimationSampler(input=times, output=buf.add(quats[:, j].astype(np.float32), "VEC4", _FLOAT),
                                            interpolation="LINEAR"))
        channels.append(gl.AnimationChannel(sampler=j, target=gl.AnimationChannelTarget(node=j, path="rotation")))
    root = (np.asarray(motion.trans, np.float64) + rest[0]).astype(np.float32)
    samplers.append(gl.AnimationSampler(input=times, output=buf.add(root, "VEC3", _FLOAT), interpolation="LINEAR"))
    channels.append(gl.AnimationChannel(sampler=N_JOINTS, target=gl.AnimationChannelTarget(node=0, path="translation")))
    if n_expr:  # the expression coefficients as the body's morph-target weights
        weights = np.zeros((n, n_expr), np.float32)
        weights[:] = np.asarray(motion.expressions, np.float32)[:n, :n_expr]
        samplers.append(gl.AnimationSampler(input=times, output=buf.add(weights.reshape(-1), "SCALAR", _FLOAT), interpolation="LINEAR"))
        channels.append(gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=N_JOINTS, path="weights")))
    gltf.animations.append(gl.Animation(name="motion", samplers=samplers, channels=channels))
    gltf.buffers.append(gl.Buffer(byteLength=len(buf.data)))
    gltf.set_binary_blob(bytes(buf.data))
    return gltf


def export_glb(motion_path: str, out: str, *, smplx_model: str | None = None) -> dict:
    """The BEAT2 motion at ``motion_path`` as a GLB at ``out`` (``motion_to_gltf``; with ``smplx_model`` its mesh,
    skinned), written whole or not at all. Returns ``{"path", "frames", "joints", "vertices"}``."""
    motion = load_motion(motion_path)
    body = resolve_body_model(smplx_model)
    mesh = None if smplx_model is None else load_smplx_mesh(smplx_model)
    gltf = motion_to_gltf(motion, body, mesh=mesh)
    _write(out, gltf.to_json(), gltf.binary_blob())
    return {"path": out, "frames": motion.num_frames, "joints": N_JOINTS,
            "vertices": gltf.accessors[gltf.meshes[0].primitives[0].attributes.POSITION].count}


def _write(out: str, document_json: str, blob: bytes) -> None:
    """A GLB at ``out``, whole or not at all (``magjax.output.glb.write_glb``: nothing the document names is read)."""
    os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
    write_glb(out + ".part", document_json, blob)
    os.replace(out + ".part", out)


# ---------------------------------------------------------------------------------------------------
# reading back, by glTF's rules


def glb_node_positions(path: str, animation: int = 0, nodes=None, glb: Glb | None = None) -> tuple[list[str], np.ndarray]:
    """(node names, world positions [T, len(nodes), 3]) of some nodes of a GLB (default: all) at every key of one of
    its animations (default the first, what a viewer plays), by glTF's rules: a node's world matrix is its parent's
    times its local one, T R S (channels replace a node's TRS) or its ``matrix``. Only the nodes asked for and their
    ancestors are evaluated, parents first (no recursion). ``glb``: the file already read."""
    glb = read_glb(path, MAX_AVATAR_BYTES) if glb is None else glb
    doc, blob = glb.document, glb.blob
    parents, order = check_document(path, doc, len(blob))
    nodes_doc = doc["nodes"]
    rest, _ = node_matrices(nodes_doc, parents, order)
    anim = doc["animations"][animation]
    times = accessor_array(doc, blob, anim["samplers"][0]["input"])[:, 0]
    keyed = {(c["target"]["node"], c["target"]["path"]): accessor_array(doc, blob, anim["samplers"][c["sampler"]]["output"])
             for c in anim["channels"] if "node" in c["target"]}
    wanted = list(range(len(nodes_doc))) if nodes is None else [int(i) for i in nodes]
    needed = set()
    for i in wanted:
        while i >= 0 and i not in needed:
            needed.add(i)
            i = int(parents[i])
    n = len(times)
    world: dict[int, np.ndarray] = {}
    for i in order:
        if i not in needed:
            continue
        if any((i, k) in keyed for k in ("translation", "rotation", "scale")):
            trs = {k: keyed[(i, k)][:n].astype(np.float64) if (i, k) in keyed else
                   np.tile(np.asarray(nodes_doc[i].get(k, default), np.float64), (n, 1))
                   for k, default in (("translation", (0, 0, 0)), ("rotation", (0, 0, 0, 1)), ("scale", (1, 1, 1)))}
            local = np.tile(np.eye(4), (n, 1, 1))
            local[:, :3, :3] = Rotation.from_quat(trs["rotation"]).as_matrix() * trs["scale"][:, None]
            local[:, :3, 3] = trs["translation"]
        else:
            local = rest[i][None]
        p = int(parents[i])
        world[i] = np.broadcast_to(local, (n, 4, 4)) if p < 0 else world[p] @ local
    names = [nd.get("name", f"node_{i}") for i, nd in enumerate(nodes_doc)]
    return [names[i] for i in wanted], np.stack([world[i][:, :3, 3] for i in wanted], 1) if wanted else np.zeros((n, 0, 3))


def glb_joint_positions(path: str) -> tuple[list[str], np.ndarray]:
    """(joint names, world positions [T, J, 3]) of a GLB's first skin at every key of its first animation
    (``glb_node_positions``)."""
    glb = read_glb(path, MAX_AVATAR_BYTES)
    return glb_node_positions(path, animation=0, nodes=glb.document["skins"][0]["joints"], glb=glb)


# ---------------------------------------------------------------------------------------------------
# another humanoid, animated


class _Blob:
    """Arrays appended to a glTF document's binary chunk (buffer 0) as 4-byte-aligned views and float accessors."""

    def __init__(self, doc: dict, blob: bytes):
        self.doc, self.data = doc, bytearray(blob)
        self.views, self.accessors = doc.setdefault("bufferViews", []), doc.setdefault("accessors", [])

    def add(self, array: np.ndarray, kind: str, bounds: bool = False) -> int:
        array = np.ascontiguousarray(array, np.float32)
        self.data += b"\0" * (-len(self.data) % 4)
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": array.nbytes})
        self.data += array.tobytes()
        acc = {"bufferView": len(self.views) - 1, "componentType": _FLOAT, "count": len(array), "type": kind}
        if bounds:
            flat = array.reshape(len(array), -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _as_trs(node: dict) -> None:
    """A node given as a matrix rewritten as its translation, rotation and scale (glTF animates TRS only)."""
    if "matrix" in node:
        m = np.asarray(node.pop("matrix"), np.float64).reshape(4, 4).T
        scale = np.linalg.norm(m[:3, :3], axis=0)
        node["translation"], node["scale"] = m[:3, 3].tolist(), scale.tolist()
        node["rotation"] = Rotation.from_matrix(m[:3, :3] / scale).as_quat().tolist()


def _rest_weights(mesh: dict) -> np.ndarray:
    """A mesh's morph-target weights at rest [K] (its ``weights``, zeros where absent or not K finite numbers)."""
    k = len(mesh["primitives"][0].get("targets", []))
    w = mesh.get("weights")
    ok = isinstance(w, list) and len(w) == k and all(isinstance(x, (int, float)) and np.isfinite(x) for x in w)
    return np.asarray(w if ok else [0.0] * k, np.float32)


def animate_avatar(avatar, moved, fps: float = FPS, expressions=None, *, keep_clips: bool = False) -> tuple[dict, bytes]:
    """(glTF document, binary chunk) of the avatar (``magjax.output.avatar.Avatar``: its meshes, materials and
    extensions kept, a VRM stays a VRM) playing ``moved`` (``magjax.output.retarget.Retargeted``): an animation
    ``magjax`` keying the rotation of each node the motion moves and the hips' translation at ``fps``; with
    ``expressions`` (``(names, weights [T, X])``, ``magjax.output.expressions.vrm_expressions``) a VRM's expression
    presets too, as the morph-target weights they bind (every target of a bound mesh keyed, the unbound at their rest
    weight). ``magjax`` is ``animations[0]``, what viewers and engines play; the character's own clips follow it with
    ``keep_clips`` and are dropped otherwise. A keyed node given as a matrix is rewritten as its TRS. Only the
    avatar's own document and binary chunk are read (it was checked whole by ``load_avatar``); the result grows with
    the frames times the moving nodes."""
    doc = copy.deepcopy(avatar.document)
    buffers = doc.setdefault("buffers", [])
    if not buffers or "uri" in buffers[0]:  # buffer 0 must be the binary chunk: put a new one in front
        buffers.insert(0, {"byteLength": 0})
        for view in doc.get("bufferViews", []):
            view["buffer"] += 1
    out = _Blob(doc, avatar.blob[: buffers[0]["byteLength"]])
    n = len(moved.local)
    nodes = doc["nodes"]
    times = out.add(np.arange(n) / float(fps), "SCALAR", bounds=True)
    samplers, channels = [], []

    def key(values: np.ndarray, kind: str, node: int, path: str) -> None:
        samplers.append({"input": times, "output": out.add(values, kind), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    hips = avatar.bones["hips"]
    for k, i in enumerate(moved.nodes):
        _as_trs(nodes[i])
        key(_continuous(moved.local[:, k:k + 1])[:, 0], "VEC4", i, "rotation")
    _as_trs(nodes[hips])
    key(moved.hips, "VEC3", hips, "translation")
    if expressions is not None and avatar.expressions:
        names, weights = expressions
        per_mesh: dict[int, np.ndarray] = {}
        for k, name in enumerate(names):
            for mesh, target, w in avatar.expressions.get(name, ()):
                if mesh not in per_mesh:
                    per_mesh[mesh] = np.tile(_rest_weights(doc["meshes"][mesh]), (n, 1))
                per_mesh[mesh][:, target] += w * np.asarray(weights[:n, k], np.float32)
        users: dict[int, list[int]] = {}
        for i, node in enumerate(nodes):
            if node.get("mesh") in per_mesh:
                users.setdefault(node["mesh"], []).append(i)
        for mesh, w in per_mesh.items():
            first, *others = users.get(mesh, [None])
            if first is not None:  # every node showing the mesh shares one sampler
                key(np.clip(w, 0, 1).reshape(-1), "SCALAR", first, "weights")
                channels.extend({"sampler": len(samplers) - 1, "target": {"node": i, "path": "weights"}} for i in others)
    own = doc.get("animations", [])
    doc["animations"] = [{"name": "magjax", "samplers": samplers, "channels": channels}] + (own if keep_clips else [])
    out.data += b"\0" * (-len(out.data) % 4)
    buffers[0]["byteLength"] = len(out.data)
    return doc, bytes(out.data)


def export_avatar_glb(motion_path: str, avatar_path: str, out: str, *, smplx_model: str | None = None,
                      bone_map: dict | None = None, head=None, keep_clips: bool = False) -> dict:
    """The BEAT2 motion at ``motion_path`` on the humanoid at ``avatar_path`` (``.vrm`` / ``.glb``), written as that
    avatar animated (``animate_avatar``; a VRM's expressions from the face: ``aa`` from the jaw, all six with ``head``,
    an SMPL-X model's ``magjax.web.face_mesh.HeadMesh``; ``keep_clips``: the character's own clips after the generated
    one) at ``out``, whole or not at all. Returns ``{"path", "frames", "bones", "kind", "scale"}``."""
    motion = load_motion(motion_path)
    avatar = load_avatar(avatar_path, bone_map)
    moved = retarget(motion, resolve_body_model(smplx_model), avatar)
    expressions = vrm_expressions(motion.poses, motion.expressions, head)
    doc, blob = animate_avatar(avatar, moved, motion.fps or FPS, expressions, keep_clips=keep_clips)
    _write(out, json.dumps(doc, separators=(",", ":"), allow_nan=False), blob)
    return {"path": out, "frames": motion.num_frames, "bones": len(avatar.bones), "kind": avatar.kind, "scale": moved.scale}
