"""Hostile variants of a humanoid glTF binary / VRM, as an attacker would write them: files that name other files
(a planted secret, by absolute path, ``../`` and ``file://``; a URL), broken indices and trees, degenerate transforms,
VRM extensions of the wrong types, damaged containers, and files built to cost memory or stack (20,000 nodes, a
5,000-deep chain listed leaf first, 20,000 unknown chunks, JSON nested 100,000 deep).

    python tests/hostile_avatars.py CHARACTER.vrm OUT_DIR     # write the variants of any glTF / VRM beside a secret

``variants(source, secret)`` gives ``(name, bytes, expected)``: ``expected`` is the fragment of the one-line refusal,
or None for a file that is awkward but valid (it must load, with bounded cost). The tests
(``tests/test_hostile_avatars.py``) send each through ``magjax export --avatar``, ``load_avatar`` and the page's drop.
"""

from __future__ import annotations

import copy
import json
import os
import struct
import sys

from magjax.output.glb import glb_bytes, read_glb

SECRET_NAME = "secret.txt"


def _glb(doc: dict, blob: bytes, text: str | None = None) -> bytes:
    """A GLB of ``doc`` (or of the JSON ``text`` as given) and ``blob``, built in memory."""
    return glb_bytes(text if text is not None else json.dumps(doc, separators=(",", ":")), blob)


def _hips(doc: dict) -> int:
    ext = doc.get("extensions", {})
    if "VRMC_vrm" in ext:
        return ext["VRMC_vrm"]["humanoid"]["humanBones"]["hips"]["node"]
    if "VRM" in ext:
        return next(b["node"] for b in ext["VRM"]["humanoid"]["humanBones"] if b["bone"] == "hips")
    return next(i for i, n in enumerate(doc["nodes"]) if n.get("name", "").endswith("Hips"))


def _head(doc: dict) -> int:
    return next(i for i, n in enumerate(doc["nodes"]) if n.get("name", "").endswith(("Head", "J_head")))


def _vrm_bones(doc: dict) -> dict | None:
    """The VRM humanoid's {bone: entry} (VRM 1.0) or None."""
    ext = doc.get("extensions", {})
    return ext["VRMC_vrm"]["humanoid"]["humanBones"] if "VRMC_vrm" in ext else None


def variants(source: str, secret: str) -> list[tuple[str, bytes, str | None]]:
    """The hostile files made from the glTF binary at ``source`` (module docstring); ``secret``: the planted file that
    must never be read (its absolute path, and relative to the folder the variants are written to: beside it)."""
    glb = read_glb(source, 2**31)
    base, blob = glb.document, glb.blob
    out: list[tuple[str, bytes, str | None]] = []

    def edit(name: str, expected: str | None, change) -> None:
        doc = copy.deepcopy(base)
        result = change(doc)
        out.append((name, _glb(doc, blob) if result is None else result, expected))

    size = os.path.getsize(secret)

    def buffer_uri(uri: str):
        def change(doc):
            doc["buffers"].append({"uri": uri, "byteLength": size})
            doc["bufferViews"].append({"buffer": len(doc["buffers"]) - 1, "byteLength": size})
        return change

    outside = "names a file outside it"
    edit("buffer naming a secret by absolute path", outside, buffer_uri(os.path.abspath(secret)))
    edit("buffer naming a secret by ../", outside, buffer_uri("../" + os.path.basename(os.path.dirname(os.path.abspath(secret)))
                                                              + "/" + os.path.basename(secret)))
    edit("buffer naming a secret by file://", outside, buffer_uri("file://" + os.path.abspath(secret)))
    edit("buffer 0 naming a secret", outside, lambda d: d["buffers"][0].update(uri=os.path.basename(secret)))
    edit("image naming a URL", outside, lambda d: d.setdefault("images", []).append({"uri": "http://127.0.0.1:9/x.png"}))
    edit("child index out of range", "not one of the", lambda d: d["nodes"][0].setdefault("children", []).append(len(d["nodes"]) + 5))
    edit("child index a string", "not one of the", lambda d: d["nodes"][0].setdefault("children", []).append("1"))
    edit("zero quaternion on the hips", "rotation quaternion has length 0", lambda d: d["nodes"][_hips(d)].update(rotation=[0, 0, 0, 0]))
    edit("three-number matrix", "matrix is not 16 finite numbers", lambda d: d["nodes"][_head(d)].update(matrix=[1, 0, 0]))
    edit("matrix with shear", "has shear", lambda d: d["nodes"][_head(d)].update(matrix=[1, 0, 0, 0, 0.5, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]))
    edit("zero scale on the hips", "zero scale", lambda d: d["nodes"][_hips(d)].update(scale=[0, 0, 0]))
    edit("mirrored hips", "is mirrored", lambda d: d["nodes"][_hips(d)].update(scale=[-1, 1, 1]))
    edit("translation of strings", "translation is not 3 finite numbers", lambda d: d["nodes"][_hips(d)].update(translation=["0", 0, 0]))
    edit("NaN translation on the hips", "the JSON document is damaged",
         lambda d: (d["nodes"][_hips(d)].update(translation=[float("nan"), 0, 0]), _glb(None, blob, json.dumps(d)))[1])
    edit("translation far out of the scene", "not in the scene", lambda d: d["nodes"][_hips(d)].update(translation=[1e300, 0, 0]))

    def two_parents(d):
        hips = _hips(d)
        d["nodes"][d["nodes"][hips]["children"][0]].setdefault("children", []).append(hips)
    edit("a node with two parents", "has two parents", two_parents)

    def cycle(d):
        n = len(d["nodes"])
        d["nodes"] += [{"name": "a", "children": [n + 1]}, {"name": "b", "children": [n]}]
    edit("a cycle of parents", "in a cycle of parents", cycle)
    edit("buffer view past its buffer", "runs past buffer", lambda d: d["bufferViews"][0].update(byteLength=10**9))
    edit("accessor on a missing buffer view", "not one of the", lambda d: d["accessors"][0].update(bufferView=10**6))
    edit("nodes not a list", "'nodes' is not a list of objects", lambda d: d.update(nodes={"0": {}}))
    edit("too many nodes", "over the limit of 50000", lambda d: d["nodes"].extend({} for _ in range(50_001)))
    edit("JSON nested 100,000 deep", "nested too deeply",
         lambda d: _glb(None, blob, json.dumps(d)[:-1] + ',"extras":' + "[" * 100_000 + "]" * 100_000 + "}"))
    edit("extensions a list", "'extensions' is [], not an object", lambda d: d.update(extensions=[]))
    if _vrm_bones(base) is not None:
        edit("VRM hips node a string", "is 'x', not a node index", lambda d: _vrm_bones(d)["hips"].update(node="x"))
        edit("VRM hips a number", "is 3, not an object", lambda d: _vrm_bones(d).update(hips=3))
        edit("VRM hips node out of range", "not one of the file's", lambda d: _vrm_bones(d)["hips"].update(node=10**6))
        edit("VRM extension a list", "extensions.VRMC_vrm is [], not an object", lambda d: d["extensions"].update(VRMC_vrm=[]))
        edit("two human bones on one node", "are both node",
             lambda d: _vrm_bones(d)["leftHand"].update(node=_vrm_bones(d)["rightHand"]["node"]))
        edit("a human bone above the hips", "is not under the hips",
             lambda d: _vrm_bones(d)["leftHand"].update(node=next(i for i,
                                                                  n in enumerate(d["nodes"]) if _hips(d) in n.get("children", []))))
        edit("expression bound to a missing morph target", "binds morph target",
             lambda d: d["extensions"]["VRMC_vrm"]["expressions"]["preset"]["aa"]["morphTargetBinds"][0].update(index=999))
    whole = _glb(base, blob)
    out.append(("truncated", whole[: len(whole) // 2], "truncated"))
    out.append(("not a glTF binary", b"these are meeting notes, not a character\n", "not a glTF binary"))
    out.append(("a second JSON chunk", _second_json(whole), "a second JSON chunk"))
    out.append(("a header longer than the file", whole[:8] + struct.pack("<I", len(whole) + 100) + whole[12:], "truncated"))

    # awkward but valid: each must load, its cost growing with the bones that move
    def deep(d):  # a 5,000-deep chain under the head, listed leaf first (each node's child comes before it)
        n, head = len(d["nodes"]), _head(d)
        chain = [{"name": f"chain_{k}", "translation": [0, 0.001, 0]} for k in range(5000)]
        for k in range(1, 5000):  # chain[k] is the parent of chain[k - 1]
            chain[k]["children"] = [n + k - 1]
        d["nodes"] += chain
        d["nodes"][head].setdefault("children", []).append(n + 4999)
    edit("a 5,000-deep chain listed leaf first", None, deep)

    def empty_nodes(d):
        n, head = len(d["nodes"]), _head(d)
        d["nodes"] += [{"name": f"empty_{k}"} for k in range(20_000)]
        d["nodes"][head].setdefault("children", []).extend(range(n, n + 20_000))
    edit("20,000 empty nodes", None, empty_nodes)
    chunks = b"".join(struct.pack("<II", 4, 0x12345678) + b"\0\0\0\0" for _ in range(20_000))
    out.append(("20,000 unknown chunks", whole[:8] + struct.pack("<I", len(whole) + len(chunks)) + whole[12:] + chunks, None))
    return out


def _second_json(whole: bytes) -> bytes:
    (json_len,) = struct.unpack_from("<I", whole, 12)
    first = whole[12: 20 + json_len]
    extra = first  # the same JSON chunk again after the binary chunk
    return whole[:8] + struct.pack("<I", len(whole) + len(extra)) + whole[12:] + extra


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    source, folder = argv
    os.makedirs(folder, exist_ok=True)
    secret = os.path.join(folder, SECRET_NAME)
    with open(secret, "w") as fh:
        fh.write("magjax-planted-secret-" + os.urandom(8).hex() + "\n")
    ext = os.path.splitext(source)[1].lower()
    for name, data, expected in variants(source, secret):
        path = os.path.join(folder, name.replace(" ", "_").replace(",", "").replace("/", "_") + ext)
        with open(path, "wb") as fh:
            fh.write(data)
        print(f"{path}: {'must load' if expected is None else 'refused: ' + expected}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
