"""Avatars written by an attacker (``tests/hostile_avatars.py``, made from the test avatars): each goes through
``load_avatar``, ``magjax export --avatar`` and the page's drop. A refused file is one line naming what is wrong (a
``ModelFileError``; exit 2 and no output; a 400 JSON line with the server still serving the avatar before it); a planted
secret that the files name is never opened (an audit hook sees every ``open``) and never in any output; the awkward but
valid files (20,000 nodes, a 5,000-deep chain, 20,000 unknown chunks) load and export with memory that grows with the
bones that move. The upload itself: a ``Content-Length`` over the limit is refused before a byte is read, a stalled body
times out, and a stalled drop does not block another."""

from __future__ import annotations

import asyncio
import json
import os
import sys
import tracemalloc

import numpy as np
import pytest
from aiohttp.test_utils import TestClient, TestServer
from hostile_avatars import SECRET_NAME, variants

from magjax.body import default_body_model
from magjax.cli import main
from magjax.core.errors import ModelFileError
from magjax.output.avatar import load_avatar
from magjax.output.glb import read_glb
from magjax.output.retarget import retarget
from magjax.readers.beat2 import load_motion
from magjax.testing.avatars import write_avatar
from magjax.web.access import HEADER, Access
from magjax.web.motions import MotionStore, load_view_motion
from magjax.web.server import build_app

SECRET = "magjax-planted-secret-5f0c2a9e"
KINDS = {"vrm1": ".vrm", "mixamo": ".glb"}
_OPENED: list[str] = []
_AUDIT = {"on": False}


def _audit(event, args):
    if _AUDIT["on"] and event == "open" and isinstance(args[0], (str, bytes, os.PathLike)):
        _OPENED.append(os.path.realpath(os.fsdecode(args[0])))


sys.addaudithook(_audit)


class _Watch:
    """Record every file this process opens while inside (``sys.addaudithook``)."""

    def __enter__(self):
        _OPENED.clear()
        _AUDIT["on"] = True
        return _OPENED

    def __exit__(self, *exc):
        _AUDIT["on"] = False


@pytest.fixture(scope="module")
def hostile(tmp_path_factory):
    """(secret path, {case: (path, expected fragment or None)}, {kind: the good avatar}) for both test avatar kinds."""
    root = tmp_path_factory.mktemp("hostile")
    secret = root / SECRET_NAME
    secret.write_text(SECRET + "\n")
    cases, good = {}, {}
    for kind, ext in KINDS.items():
        good[kind] = write_avatar(root / "good" / f"{kind}{ext}", kind)
        folder = root / kind
        folder.mkdir()
        for k, (name, data, expected) in enumerate(variants(str(good[kind]), str(secret))):
            path = folder / f"case{k:02d}{ext}"
            path.write_bytes(data)
            cases[f"{kind}: {name}"] = (path, expected)
    return secret, cases, good


@pytest.fixture(scope="module")
def clip(tiny_corpus):
    return tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"


def test_load_avatar_refuses_each_in_one_line(hostile):
    secret, cases, _ = hostile
    wrong = []
    with _Watch() as opened:
        for case, (path, expected) in cases.items():
            try:
                avatar = load_avatar(path)
            except ModelFileError as exc:
                if expected is None or expected not in str(exc) or "\n" in str(exc) or str(path) not in str(exc):
                    wrong.append(f"{case}: {exc}")
            except Exception as exc:  # noqa: BLE001 (anything else is the failure under test)
                wrong.append(f"{case}: {type(exc).__name__}: {exc}"[:300])
            else:
                if expected is not None:
                    wrong.append(f"{case}: accepted, should be refused with {expected!r}")
                elif len(avatar.moving) > 60:
                    wrong.append(f"{case}: {len(avatar.moving)} moving nodes")
    assert not wrong, "\n".join(wrong)
    assert os.path.realpath(secret) not in opened and len(cases) >= 60


def test_breaking_the_validation_lets_the_cases_through(hostile, monkeypatch):
    """The cases test the checks: with the document check switched off, the cases it refuses are no longer its line."""
    _, cases, _ = hostile
    monkeypatch.setattr("magjax.output.avatar.check_document", lambda path, doc, n: _unchecked(doc))
    caught = 0
    for path, expected in cases.values():
        if expected is None:
            continue
        try:
            load_avatar(path)
            caught += 1  # accepted: the check was what refused it
        except ModelFileError as exc:
            caught += expected not in str(exc)
        except Exception:  # noqa: BLE001 (a traceback: what the checks are for)
            caught += 1
    assert caught >= 20


def _unchecked(doc):
    """(parents, order) of the nodes as they are, nothing checked (a node seen twice is visited once)."""
    nodes = doc["nodes"] if isinstance(doc.get("nodes"), list) else []
    parents = np.full(len(nodes), -1)
    for i, n in enumerate(nodes):
        for c in n.get("children", []) if isinstance(n, dict) else []:
            parents[c] = i
    order = [i for i in range(len(nodes)) if parents[i] < 0]
    seen, k = set(order), 0
    while k < len(order):
        for c in nodes[order[k]].get("children", []):
            if c not in seen:
                seen.add(c)
                order.append(c)
        k += 1
    return parents, order


def test_export_refuses_each_in_one_line_and_writes_only_its_own(hostile, clip, tmp_path, capsys):
    secret, cases, _ = hostile
    wrong = []
    out = tmp_path / "out.glb"
    with _Watch() as opened:
        for case, (path, expected) in cases.items():
            capsys.readouterr()
            code = main(["export", "--format", "glb", str(clip), "--avatar", str(path), "--out", str(out)])
            err = capsys.readouterr().err
            if expected is not None:
                if code != 2 or err.count("\n") != 1 or expected not in err or out.exists():
                    wrong.append(f"{case}: exit {code}, {err[:300]!r}")
                continue
            if code != 0 or err or SECRET.encode() in out.read_bytes():
                wrong.append(f"{case}: exit {code}, {err[:300]!r}")
                continue
            glb = read_glb(str(out), 2**30)
            if [a["name"] for a in glb.document["animations"]] != ["magjax"]:
                wrong.append(f"{case}: animations {[a['name'] for a in glb.document['animations']]}")
            out.unlink()
    assert not wrong, "\n".join(wrong)
    assert os.path.realpath(secret) not in opened


def test_valid_but_heavy_files_cost_what_moves(hostile, clip):
    """20,000 nodes, a 5,000-deep chain: retargeting a 12-s motion allocates what the plain avatar's does, give or
    take the node table (the nodes that do not move are never evaluated per frame)."""
    _, cases, good = hostile
    motion, body = load_motion(clip), default_body_model()
    retarget(motion, body, load_avatar(good["mixamo"]))  # compiled before anything is traced
    peaks = {}
    for case in ("mixamo: 20,000 empty nodes", "mixamo: a 5,000-deep chain listed leaf first"):
        for name, path in (("plain", good["mixamo"]), (case, cases[case][0])):
            tracemalloc.start()
            avatar = load_avatar(path)
            moved = retarget(motion, body, avatar)
            peaks[name] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            assert moved.local.shape == (motion.num_frames, len(avatar.moving), 4)
    for peak in peaks.values():  # 20,000 nodes' rest matrices are 20 MB (local and world, float64)
        assert peak < peaks["plain"] + 40e6, peaks


def _drop(client, path, name, token):
    return client.post("/api/avatar", data=open(path, "rb").read(), headers={"X-Filename": name, HEADER: token})


def test_the_page_drop_refuses_each_and_keeps_the_avatar(hostile, tiny_corpus):
    secret, cases, good = hostile
    store = MotionStore(body=default_body_model())
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"
    store.add(load_view_motion(str(clip), default_body_model()))
    access = Access.new()

    async def go():
        wrong = []
        async with TestClient(TestServer(build_app(store, access=access))) as client:
            async with _drop(client, good["vrm1"], "mine.vrm", access.token) as r:
                assert r.status == 200
            for case, (path, expected) in cases.items():
                name = "dropped" + os.path.splitext(str(path))[1]
                async with _drop(client, path, name, access.token) as r:
                    text = await r.text()
                if SECRET in text:
                    wrong.append(f"{case}: the secret in the answer")
                if expected is not None:
                    line = json.loads(text).get("error", "")
                    if r.status != 400 or expected not in line or "\n" in line or not line.startswith(f"magjax: error: {name}: "):
                        wrong.append(f"{case}: {r.status} {text[:300]}")
                    info = await (await client.get("/api/info", headers={HEADER: access.token})).json()
                    if info["avatar"]["name"] != "mine.vrm":
                        wrong.append(f"{case}: the avatar before it was replaced")
                elif r.status != 200:
                    wrong.append(f"{case}: {r.status} {text[:300]}")
                else:  # a valid one replaced it: put the first one back
                    async with _drop(client, good["vrm1"], "mine.vrm", access.token) as back:
                        assert back.status == 200
                track = await client.get("/api/motions/m0/avatar", headers={HEADER: access.token})
                if track.status != 200:
                    wrong.append(f"{case}: the track after it is {track.status}")
        return wrong

    with _Watch() as opened:
        wrong = asyncio.run(go())
    assert not wrong, "\n".join(wrong)
    assert os.path.realpath(secret) not in opened


async def _raw(port: int, head: str, body: bytes = b"", wait: float = 0.0) -> tuple[bytes, float]:
    """Send ``head`` and ``body`` over a plain socket and read the answer (after ``wait`` seconds of stalling)."""
    loop = asyncio.get_running_loop()
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    start = loop.time()
    writer.write(head.encode() + body)
    await writer.drain()
    data = await asyncio.wait_for(reader.read(65536), 30)
    writer.close()
    return data, loop.time() - start


def test_the_upload_is_bounded_before_and_while_it_is_read(hostile, tiny_corpus):
    """A 10 GB ``Content-Length`` is 413 at once; a body that stalls is 408 after the idle timeout, and while it
    stalls another drop goes through (the avatar lock is not held while a body arrives)."""
    _, _, good = hostile
    store = MotionStore(body=default_body_model())
    access = Access.new()

    async def go():
        app = build_app(store, access=access, receive_timeouts=(1.0, 30.0))
        async with TestClient(TestServer(app)) as client:
            port = client.server.port
            head = lambda length: (f"POST /api/avatar HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{HEADER}: {access.token}\r\n"
                                   f"X-Filename: big.vrm\r\nContent-Length: {length}\r\n\r\n")
            big, big_s = await _raw(port, head(10 * 2**30), b"glTF")
            stalled = asyncio.ensure_future(_raw(port, head(10**6), b"glTF\x02\x00\x00\x00"))
            await asyncio.sleep(0.2)
            async with _drop(client, good["vrm1"], "mine.vrm", access.token) as r:
                meanwhile = r.status
            slow, slow_s = await stalled
        return big, big_s, meanwhile, slow, slow_s

    big, big_s, meanwhile, slow, slow_s = asyncio.run(go())
    assert big.startswith(b"HTTP/1.1 413") and b"over the server's limit of 100 MB" in big
    assert meanwhile == 200 and store.avatar is not None and store.avatar.kind == "vrm1"
    assert slow.startswith(b"HTTP/1.1 408") and b"the upload stalled" in slow and slow_s < 10


def test_a_track_is_computed_once_whatever_the_requests(hostile, tiny_corpus, monkeypatch):
    """Eight concurrent requests for one motion's avatar track: one computation, every request its result; a failed
    one is not kept (the next request computes again)."""
    import threading
    import time

    import magjax.web.motions as motions

    _, _, good = hostile
    store = MotionStore(avatar=load_avatar(good["vrm1"]), body=default_body_model())
    clip = tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"
    motion_id = store.add(load_view_motion(str(clip), default_body_model()))
    calls, real = [], motions.avatar_track

    def counted(*args, **kw):
        calls.append(1)
        time.sleep(0.3)  # long enough for every request to arrive while it runs
        if len(calls) == 1:
            raise RuntimeError("the first computation fails")
        return real(*args, **kw)

    monkeypatch.setattr(motions, "avatar_track", counted)
    with pytest.raises(RuntimeError):
        store.avatar_track(motion_id)
    results = []
    threads = [threading.Thread(target=lambda: results.append(store.avatar_track(motion_id))) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 2 and len(results) == 8 and all(r is results[0] for r in results)
    assert results[0].shape[1] == 4 * len(store.avatar.moving) + 3 + 1  # the moving nodes, the hips, "aa"


def _png() -> bytes:
    """A 1 x 1 PNG (the texture a .gltf names beside it)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0\xc8\x80\x40")) + chunk(b"IEND", b""))


def _as_gltf(source, folder, buffer_uri="scene.bin", image_uri="textures/skin%20tone.png"):
    """The GLB at ``source`` as ``folder/scene.gltf``: its binary chunk as ``scene.bin``, a texture beside it."""
    glb = read_glb(str(source), 2**30)
    doc = json.loads(json.dumps(glb.document))
    (folder / "textures").mkdir(parents=True, exist_ok=True)
    (folder / "scene.bin").write_bytes(glb.blob)
    (folder / "textures" / "skin tone.png").write_bytes(_png())
    doc["buffers"][0]["uri"] = buffer_uri
    doc["images"] = [{"uri": image_uri}]
    doc["textures"] = [{"source": 0}]
    doc.setdefault("materials", []).append({"name": "skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}})
    (folder / "scene.gltf").write_text(json.dumps(doc))
    return folder / "scene.gltf"


def test_a_gltf_reads_only_the_files_beside_it(hostile, clip, tmp_path, capsys):
    """A .gltf with its buffer and a texture beside it (a Sketchfab download) loads as its GLB does and exports as one
    self-contained GLB holding both; a .gltf naming anything outside its folder (``..``, an absolute path, ``file:``,
    a URL, a percent-encoded ``..``, a symlink out, a folder) is one line, and the planted secret is never opened."""
    from gltf_tools import validate

    secret, _, good = hostile
    gltf = _as_gltf(good["mixamo"], tmp_path / "ok")
    a, b = load_avatar(gltf), load_avatar(good["mixamo"])
    assert a.bones == b.bones and np.allclose(a.world, b.world) and a.kind == "gltf"
    out = tmp_path / "moved.glb"
    assert main(["export", "--format", "glb", str(clip), "--avatar", str(gltf), "--out", str(out)]) == 0
    written = read_glb(str(out), 2**30)
    assert all("uri" not in x for x in written.document["buffers"] + written.document["images"])
    assert _png() in written.blob and validate(out)["errors"] == 0
    store, access = MotionStore(avatar=a, body=default_body_model()), Access.new()

    async def served():  # the page fetches the .gltf's files packed as one GLB, nothing beside it
        async with TestClient(TestServer(build_app(store, access=access))) as client:
            r = await client.get("/api/avatar", headers={HEADER: access.token})
            return r.status, await r.read()

    status, body = asyncio.run(served())
    (tmp_path / "served.glb").write_bytes(body)
    assert status == 200 and load_avatar(tmp_path / "served.glb").bones == a.bones and _png() in body
    bad = {"../" + SECRET_NAME: "outside the .gltf's folder", str(secret): "outside the .gltf's folder",
           "file://" + str(secret): "outside the .gltf's folder", "http://127.0.0.1:9/scene.bin": "outside the .gltf's folder",
           "%2e%2e/" + SECRET_NAME: "outside the .gltf's folder", "textures/../../" + SECRET_NAME: "outside the .gltf's folder",
           "..\\" + SECRET_NAME: "outside the .gltf's folder", "link.bin": "a link out of the .gltf's folder",
           "textures": "not a file beside the .gltf"}
    wrong = []
    with _Watch() as opened:
        for k, (uri, words) in enumerate(bad.items()):
            for field in ("buffer_uri", "image_uri"):
                path = _as_gltf(good["mixamo"], secret.parent / f"bad{k}{field}", **{field: uri})
                if uri == "link.bin":  # a link beside the .gltf, to the secret outside its folder
                    (path.parent / "link.bin").symlink_to(secret)
                capsys.readouterr()
                code = main(["export", "--format", "glb", str(clip), "--avatar", str(path), "--out", str(out)])
                err = capsys.readouterr().err
                if code != 2 or words not in err or err.count("\n") != 1:
                    wrong.append(f"{field} {uri!r}: exit {code}, {err[:200]!r}")
    assert not wrong, "\n".join(wrong)
    assert os.path.realpath(secret) not in opened
