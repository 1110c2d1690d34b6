"""Humanoid avatars built from SMPL-X's skeleton, for the retargeting tests and benchmarks (no downloaded character): SMPL-X's skeleton in
other proportions (longer legs, shorter arms, a longer spine), another rest pose (an A-pose, arms 40 degrees down, where
SMPL-X's rest is close to a T-pose), every bone's rest frame turned by a random roll (the child offsets expressed in it), an extra
unmapped bone, and a skinned box per bone so that a viewer has something to draw. Written as a Mixamo-named glTF
binary, a VRM 1.0 and a VRM 0.x (facing -Z, as VRM 0.x does)."""

from __future__ import annotations

import pathlib

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from magjax.body import default_body_model
from magjax.body.humanoid import BONE_MAPS, SMPLX_BONES
from magjax.body.skeleton import JOINT_NAMES, PARENTS

_LEGS = ("hip", "knee", "ankle", "foot")
_ARM_JOINTS = ("collar", "shoulder", "elbow", "wrist")
_FINGERS = ("index", "middle", "ring", "pinky", "thumb")


def _proportioned() -> np.ndarray:
    """World rest positions [55, 3]: SMPL-X's, with legs x1.15, arms x0.9 and the spine x1.1, arms in an A-pose."""
    rest = np.asarray(default_body_model().rest_joints, np.float64)
    out = np.zeros_like(rest)
    for j, p in enumerate(PARENTS):
        name = JOINT_NAMES[j]
        if p < 0:
            out[j] = rest[j] * [1, 1.15, 1]
            continue
        offset = rest[j] - rest[p]
        if any(k in name for k in _LEGS):
            offset = offset * 1.15
        elif any(k in name for k in ("spine", "neck", "head")):
            offset = offset * 1.1
        elif any(k in name for k in _ARM_JOINTS[1:]) or "_" in name and name.split("_")[1][:-1] in _FINGERS:
            offset = offset * 0.9
            if any(name.endswith(k) for k in _ARM_JOINTS[2:]):  # A-pose: the upper arm and forearm 40 degrees down
                side = 1.0 if name.startswith("left") else -1.0
                offset = np.linalg.norm(offset) * np.array([side * np.cos(np.radians(40)), -np.sin(np.radians(40)), 0.0])
        out[j] = out[p] + offset
    return out


def _box(center: np.ndarray, size: float):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64) * size + center
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4),
             (1, 5, 7), (1, 7, 3)]
    return corners, np.asarray(faces)


def write_avatar(path: pathlib.Path, kind: str = "mixamo", seed: int = 0, drop: tuple[str, ...] = (),
                 humanoid: bool = True, hair: int = 0) -> pathlib.Path:
    """Write a test avatar: ``kind`` "mixamo" (node names ``mixamorig:...``, and a clip of its own at rest,
    ``Armature|mixamo.com|Layer0``, as Mixamo's downloads carry), "vrm1" or "vrm0"; ``drop``: human bones to leave
    unnamed / unlisted (a broken humanoid); ``humanoid=False``: a VRM without its humanoid bones; ``hair``: that many
    more unmapped nodes, strands of 10 hung from the head (as VRoid's hair and spring bones)."""
    world = _proportioned()
    if kind == "vrm0":
        world = world * [-1, 1, -1]  # turned 180 degrees about Y: facing -Z
    bone_of = dict(SMPLX_BONES)
    mixamo = BONE_MAPS["mixamo"]
    names = []
    for joint in JOINT_NAMES:
        bone = bone_of[joint]
        if kind == "mixamo":
            names.append("mixamorig:" + mixamo[bone] if bone in mixamo and bone not in drop else f"extra_{joint}")
        else:
            names.append(f"J_{bone}")
    # random rolls: each node's world rest rotation; locals and translations follow
    world_rot = Rotation.random(len(JOINT_NAMES), random_state=seed).as_matrix()
    world_rot[0] = np.eye(3)
    gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator="magjax tests"))
    for j, p in enumerate(PARENTS):
        if p < 0:
            t, r = world[j], Rotation.from_matrix(world_rot[j])
        else:
            t = world_rot[p].T @ (world[j] - world[p])
            r = Rotation.from_matrix(world_rot[p].T @ world_rot[j])
        children = [c for c in range(len(PARENTS)) if PARENTS[c] == j]
        gltf.nodes.append(gl.Node(name=names[j], translation=t.tolist(), rotation=r.as_quat().tolist(), children=children))
    end = len(gltf.nodes)  # an unmapped leaf above the head
    gltf.nodes.append(gl.Node(name="HeadTop_End", translation=(world_rot[15].T @ [0, 0.15, 0]).tolist()))
    gltf.nodes[15].children = list(gltf.nodes[15].children or []) + [end]
    for k in range(hair):  # strands of 10 nodes, each 1 cm below the one before
        i = len(gltf.nodes)
        gltf.nodes.append(gl.Node(name=f"Hair_{k // 10:03d}_{k % 10}", translation=[0.0, -0.01, 0.0] if k % 10 else
                                  (world_rot[15].T @ [0.05 * np.cos(k), 0.1, 0.05 * np.sin(k)]).tolist()))
        parent = 15 if k % 10 == 0 else i - 1
        gltf.nodes[parent].children = list(gltf.nodes[parent].children or []) + [i]
    root = len(gltf.nodes)
    gltf.nodes.append(gl.Node(name="Armature", children=[0]))  # an unmapped root above the hips
    # a box per joint, skinned rigidly to it
    verts, faces, joints = [], [], []
    for j in range(len(JOINT_NAMES)):
        v, f = _box(world[j], 0.02 if j < 25 else 0.006)
        faces.append(f + 8 * j)
        verts.append(v)
        joints += [j] * 8
    verts, faces = np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)
    blob = bytearray()

    def add(array, kind_, comp, target=None, bounds=False):
        array = np.ascontiguousarray(array)
        while len(blob) % 4:
            blob.append(0)
        gltf.bufferViews.append(gl.BufferView(buffer=0, byteOffset=len(blob), byteLength=array.nbytes, target=target))
        blob.extend(array.tobytes())
        acc = gl.Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=comp, count=len(array), type=kind_)
        if bounds:
            flat = array.reshape(len(array), -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        gltf.accessors.append(acc)
        return len(gltf.accessors) - 1

    jw = np.zeros((len(verts), 4), np.uint16)
    jw[:, 0] = joints
    ww = np.zeros((len(verts), 4), np.float32)
    ww[:, 0] = 1
    attrs = gl.Attributes(POSITION=add(verts, "VEC3", 5126, 34962, True), JOINTS_0=add(jw, "VEC4", 5123, 34962),
                          WEIGHTS_0=add(ww, "VEC4", 5126, 34962))
    targets = [gl.Attributes(POSITION=add(np.full_like(verts, 0.01 * (k + 1)), "VEC3", 5126, 34962, True)) for k in range(6)]
    indices = add(faces.reshape(-1), "SCALAR", 5125, 34963)
    gltf.meshes.append(gl.Mesh(name="body", primitives=[gl.Primitive(attributes=attrs, indices=indices, targets=targets)],
                               weights=[0.0] * 6))
    ibm = np.tile(np.eye(4, dtype=np.float32), (len(JOINT_NAMES), 1, 1))
    for j in range(len(JOINT_NAMES)):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = world_rot[j], world[j]
        ibm[j] = np.linalg.inv(m)
    ibm_accessor = add(ibm.transpose(0, 2, 1).reshape(-1, 16), "MAT4", 5126)
    gltf.skins.append(gl.Skin(joints=list(range(len(JOINT_NAMES))), inverseBindMatrices=ibm_accessor))
    mesh_node = len(gltf.nodes)
    gltf.nodes.append(gl.Node(name="body", mesh=0, skin=0))
    gltf.scenes.append(gl.Scene(nodes=[root, mesh_node]))
    gltf.scene = 0
    if kind == "mixamo":  # the character's own clip: two keys of every bone at rest (Mixamo's T-pose "animation")
        times = add(np.asarray([0.0, 1.0], np.float32), "SCALAR", 5126, bounds=True)
        samplers, channels = [], []
        for j in range(len(JOINT_NAMES)):
            for path_, value in (("rotation", gltf.nodes[j].rotation), ("translation", gltf.nodes[j].translation)):
                if path_ == "translation" and j:
                    continue
                out = add(np.tile(np.asarray(value, np.float32), (2, 1)), "VEC4" if path_ == "rotation" else "VEC3", 5126)
                samplers.append(gl.AnimationSampler(input=times, output=out, interpolation="LINEAR"))
                channels.append(gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=j, path=path_)))
        gltf.animations.append(gl.Animation(name="Armature|mixamo.com|Layer0", samplers=samplers, channels=channels))
    human = {bone_of[JOINT_NAMES[j]]: j for j in range(len(JOINT_NAMES)) if bone_of[JOINT_NAMES[j]] not in drop}
    presets = {"aa": 0, "ih": 1, "ou": 2, "ee": 3, "oh": 4, "blink": 5}
    if kind == "vrm1":
        gltf.extensionsUsed = ["VRMC_vrm"]
        gltf.extensions = {"VRMC_vrm": {"specVersion": "1.0", "meta": {"name": "magjax test", "licenseUrl": "https://vrm.dev/licenses/1.0/",
                                                                       "authors": ["magjax tests"]},
                                        "humanoid": {"humanBones": {b: {"node": n} for b, n in human.items()} if humanoid else {}},
                                        "expressions": {"preset": {k: {"morphTargetBinds": [{"node": mesh_node, "index": i, "weight": 1.0}]}
                                                                   for k, i in presets.items()}}}}
    elif kind == "vrm0":
        thumbs = {"ThumbMetacarpal": "ThumbProximal", "ThumbProximal": "ThumbIntermediate"}

        def old(b):
            for new, was in thumbs.items():
                if b.endswith(new):
                    return b[: -len(new)] + was
            return b

        gltf.extensionsUsed = ["VRM"]
        gltf.extensions = {"VRM": {"specVersion": "0.0", "meta": {"title": "magjax test"},
                                   "humanoid": {"humanBones": [{"bone": old(b), "node": n, "useDefaultValues": True}
                                                               for b, n in human.items()] if humanoid else []},
                                   "blendShapeMaster": {"blendShapeGroups": [
                                       {"name": k.upper(), "presetName": {"aa": "a", "ih": "i", "ou": "u", "ee": "e", "oh": "o"}.get(k, k),
                                        "binds": [{"mesh": 0, "index": i, "weight": 100}]} for k, i in presets.items()]}}}
    gltf.buffers.append(gl.Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(bytes(blob))
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    gltf.save_binary(str(path))
    return path
