"""The browser page: the server's routes and limits (aiohttp's test client), ``magjax serve`` as a user runs it
(a subprocess, stopped with Ctrl-C), and the page in a real headless Chromium (skipped, with how to install
it, where there is none)."""

from __future__ import annotations

import asyncio
import io
import json
import os
import pathlib
import shutil
import signal
import socket
import time

import aiohttp
import numpy as np
import pytest
import soundfile
from aiohttp.test_utils import TestClient, TestServer

from magjax.body import default_body_model
from magjax.cli import main
from magjax.core.live import LiveConfig
from magjax.testing.browser import REQUIRE, ServerProcess, chromium, missing_browser, require_browser, wait_for
from magjax.web.access import HEADER, Access
from magjax.web.motions import MotionStore, load_view_motion, motion_joints
from magjax.web.server import build_app

CLIP = "1_alpha_0_3_3"


def _paths(corpus):
    return str(corpus / "smplxflame_30" / f"{CLIP}.npz"), str(corpus / "wave16k" / f"{CLIP}.wav")


ACCESS = Access.new()


def _call(app, fn, token: str | None = ACCESS.token):
    """``await fn(client)`` against ``app`` (built with ``access=ACCESS``) on a test server, the client
    sending ``token``."""

    async def go():
        async with TestClient(TestServer(app), headers={HEADER: token} if token else {}) as client:
            return await fn(client)

    return asyncio.run(go())


def test_view_serves_the_motions_and_nothing_but_the_pages_files(tiny_corpus):
    npz, wav = _paths(tiny_corpus)
    body = default_body_model()
    store = MotionStore()
    first = load_view_motion(npz, body, audio=wav)
    store.add(first)
    store.add(load_view_motion(npz, body, name="copy"))

    async def fn(client):
        info = await (await client.get("/api/info")).json()
        joints = await (await client.get("/api/motions/m0/joints")).read()
        page = await client.get("/")
        three = await client.get("/static/vendor/three/three.module.js")
        licence = await (await client.get("/static/vendor/three/LICENSE")).text()
        wav_back = await (await client.get("/api/motions/m0/audio")).read()
        refused = [(await client.get(p)).status for p in ("/api/motions/m7/joints", "/api/motions/m1/audio", "/etc/passwd")]
        no_jobs = await client.post("/api/jobs", data={"audio": io.BytesIO(b"x")})
        return info, joints, page.status, three.status, licence, wav_back, refused, no_jobs.status

    info, joints, page, three, licence, wav_back, refused, no_jobs = _call(build_app(store, access=ACCESS), fn)
    assert info["mode"] == "view" and [m["name"] for m in info["motions"]] == [CLIP, "copy"]
    assert info["motions"][0]["audio"] and info["motions"][1]["audio"] is None
    assert info["skeleton"]["parents"][0] == -1 and len(info["skeleton"]["parents"]) == 56 and info["skeleton"]["names"][-1] == "chin"
    got = np.frombuffer(joints, "<f4").reshape(-1, 56, 3)
    from magjax.readers.beat2 import load_motion

    np.testing.assert_array_equal(got, motion_joints(body, load_motion(npz)))
    assert got.shape[0] == info["motions"][0]["frames"] and np.ptp(got[:, 20], axis=0).max() > 0.01  # the wrist moves
    assert page == 200 and three == 200 and "MIT License" in licence
    assert wav_back == pathlib.Path(wav).read_bytes()
    assert all(s in (403, 404) for s in refused), refused
    assert no_jobs == 404  # view serves motions only


async def _raw_get(host: str, port: int, target: str) -> tuple[int, bytes]:
    """(status, body) of ``GET target`` sent byte for byte as given (no client normalises it first)."""
    reader, writer = await asyncio.open_connection(host, port)
    writer.write(f"GET {target} HTTP/1.1\r\nHost: {host}:{port}\r\nConnection: close\r\n\r\n".encode())
    await writer.drain()
    data = await reader.read()
    writer.close()
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), body


TRAVERSALS = ("/static/../secret.txt", "/static/%2e%2e/secret.txt", "/static/%2E%2E/secret.txt", "/static/..%2fsecret.txt",
              "/static/%2e%2e%2fsecret.txt", "/static/..\\secret.txt", "/static/..%5csecret.txt", "/static/vendor/../../secret.txt",
              "/static/vendor/%2e%2e/%2e%2e/secret.txt", "/static/.%2e/secret.txt", "/static//../secret.txt",
              "/static/%252e%252e/secret.txt", "/static/link.txt", "/static/linked/secret.txt", "/static/" + "/..%2f" * 3 + "secret.txt")


def test_static_files_refuse_every_way_out(tmp_path, monkeypatch):
    """Raw requests (no client in between to normalise them): ``..`` plain, percent-encoded and double-encoded,
    encoded slashes and backslashes, and symlinks inside the static folder (to a file and to a folder) never
    serve a file outside it; the page's own files still come."""
    import magjax.web.server as server

    static = tmp_path / "static"
    shutil.copytree(server.STATIC, static)
    (tmp_path / "secret.txt").write_text("SECRET-OUTSIDE-STATIC")
    (static / "link.txt").symlink_to(tmp_path / "secret.txt")
    (static / "linked").symlink_to(tmp_path, target_is_directory=True)
    monkeypatch.setattr(server, "STATIC", str(static))

    async def fn(client):
        host, port = client.server.host, client.server.port
        page = await _raw_get(host, port, "/static/app.js")
        return page, {t: await _raw_get(host, port, t) for t in TRAVERSALS}

    page, answers = _call(build_app(MotionStore(), access=ACCESS), fn)
    assert page[0] == 200 and page[1] == (static / "app.js").read_bytes()
    leaked = {t: status for t, (status, body) in answers.items() if b"SECRET-OUTSIDE-STATIC" in body or status < 400}
    assert not leaked, leaked
    assert all(status in (400, 403, 404) for status, _ in answers.values()), {t: a[0] for t, a in answers.items()}


def test_the_head_mesh_and_face_track_of_an_smplx_model(tiny_corpus, smplx_model_file):
    """With an SMPL-X model file the page gets the head's mesh (vertices the head, jaw and eyes hold, at rest from
    the head joint; their expression directions as morph targets; the jaw's weight) and each motion's face track
    (the head's world rotation and the jaw's as quaternions, then the coefficients), over the routes."""
    from scipy.spatial.transform import Rotation

    from magjax.body.kinematics import forward_kinematics, load_smplx_model
    from magjax.readers.beat2 import load_motion
    from magjax.web.face_mesh import face_track, head_mesh

    head = head_mesh(smplx_model_file)
    with np.load(smplx_model_file) as d:
        w, v, dirs, reg, faces = d["weights"], d["v_template"], d["shapedirs"], d["J_regressor"], d["f"]
    keep = np.flatnonzero(w[:, [15, 22, 23, 24]].sum(1) > 0.5)
    assert len(head.rest) == len(keep) > 100 and head.num_expressions == 10  # the test file's 10 coefficients
    np.testing.assert_allclose(head.rest, v[keep] - reg[15] @ v, atol=1e-6)
    np.testing.assert_allclose(head.morphs[3], dirs[keep, :, 13], atol=1e-7)  # coefficient 3 after the 10 betas
    np.testing.assert_allclose(head.jaw_weight, w[keep, 22] / w[keep][:, [15, 22, 23, 24]].sum(1), atol=1e-6)
    assert len(head.triangles)
    np.testing.assert_array_equal(keep[head.triangles], faces[np.all(np.isin(faces, keep), 1)])  # the model's triangles among them
    npz, _ = _paths(tiny_corpus)
    motion = load_motion(npz)
    body = load_smplx_model(smplx_model_file)
    track = face_track(body, motion.poses, motion.betas, motion.expressions, 10)
    assert track.shape == (motion.num_frames, 18)
    _, rot = forward_kinematics(body, motion.poses[:5], motion.betas, return_rotations=True)
    np.testing.assert_allclose(Rotation.from_quat(track[:5, :4]).as_matrix(), np.asarray(rot[:, 15]), atol=1e-5)
    np.testing.assert_allclose(Rotation.from_quat(track[:, 4:8]).as_rotvec(), motion.poses[:, 66:69], atol=1e-5)
    np.testing.assert_array_equal(track[:, 8:], motion.expressions[:, :10])

    store = MotionStore(head)
    store.add(load_view_motion(npz, body, head=head))

    async def fn(client):
        info = await (await client.get("/api/info")).json()
        mesh = await (await client.get("/api/face_mesh")).read()
        got = await (await client.get("/api/motions/m0/face")).read()
        return info, mesh, got

    info, mesh, got = _call(build_app(store, access=ACCESS), fn)
    m = info["face_mesh"]
    assert m == {"vertices": len(keep), "triangles": len(head.triangles), "expressions": 10, "jaw_offset": list(head.jaw_offset)}
    assert len(mesh) == 4 * (4 * m["vertices"] + 3 * 10 * m["vertices"] + 3 * m["triangles"])
    np.testing.assert_array_equal(np.frombuffer(got, "<f4").reshape(-1, 18), track)
    assert info["motions"][0]["face"] == "/api/motions/m0/face"


def test_view_bad_inputs_are_one_line_and_exit_2(tiny_corpus, tmp_path, capsys):
    npz, wav = _paths(tiny_corpus)
    text = tmp_path / "notes.npz"
    text.write_text("not an npz")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    cases = [
        ([str(tmp_path / "missing.npz")], "motion file not found"),
        ([str(text)], "cannot read the npz"),
        ([npz, "--audio", str(tmp_path / "none.wav")], "audio file not found"),
        ([npz, npz, "--names", "a"], "--names gives 1 names for 2 motions"),
        ([npz, "--port", str(port)], f"cannot listen on 127.0.0.1:{port}"),
    ]
    serve = [(["--checkpoint", str(tmp_path / "no_run")], "no_run"), ([npz, "--checkpoint", str(tmp_path)], str(tmp_path))]
    try:
        for args, expected in [(["view", *a], e) for a, e in cases] + [(["serve", *a], e) for a, e in serve]:
            assert main(args) == 2, args
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and err[0].startswith("magjax: error:") and expected in err[0], (args, err)
    finally:
        busy.close()


# ----------------------------------------------------------------------------------------- magjax serve
@pytest.fixture(scope="module")
def served(stage2, tmp_path_factory):
    """``magjax serve`` on the tiny run, hop 0.5 s, one live stream at most, a 1-MB upload limit; its job folders
    under ``served.tmp`` (its TMPDIR)."""
    tmp = tmp_path_factory.mktemp("serve_tmp")
    server = ServerProcess("serve", "--checkpoint", str(stage2 / "mmag"), "--max-upload-mb", "1", "--queue", "2",
                           env={"TMPDIR": str(tmp)})
    server.tmp = tmp
    yield server
    rc, err = server.stop()
    assert rc == 0 and "magjax: stopped" in err, err[-2000:]  # Ctrl-C stops it cleanly


def _http(server, fn, token: str | None = None):
    """``await fn(session)`` with a client session on a ``ServerProcess``, sending its token (or ``token``)."""

    async def go():
        async with aiohttp.ClientSession(server.origin, headers={HEADER: token or server.token}) as session:
            return await fn(session)

    return asyncio.run(go())


def _upload(session, data: bytes, name: str, **fields):
    form = aiohttp.FormData()
    form.add_field("audio", data, filename=name, content_type="audio/wav")
    for k, v in fields.items():
        form.add_field(k, v)
    return session.post("/api/jobs", data=form)


def test_serve_generates_an_upload_as_magjax_generate_does(served, stage2, tiny_corpus, tmp_path):
    _, wav = _paths(tiny_corpus)

    async def fn(session):
        async with _upload(session, open(wav, "rb").read(), "take one.wav") as res:
            job = await res.json()
        assert res.status == 200 and job["state"] in ("queued", "running"), job
        for _ in range(600):
            async with session.get(f"/api/jobs/{job['id']}") as res:
                job = await res.json()
            if job["state"] in ("done", "failed"):
                break
            await asyncio.sleep(0.2)
        assert job["state"] == "done", job
        files = {}
        for kind, url in job["downloads"].items():
            async with session.get(url) as res:
                assert res.status == 200, (kind, await res.text())
                files[kind] = await res.read()
        async with session.get(f"/api/motions/{job['motion']}/joints") as res:
            joints = np.frombuffer(await res.read(), "<f4")
        return job, files, joints

    job, files, joints = _http(served, fn)
    assert job["name"] == "take_one.wav" and job["progress"] == 1.0
    out = tmp_path / "cli.npz"
    assert main(["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", wav, "--out", str(out), "--no-progress"]) == 0
    served_npz = np.load(io.BytesIO(files["npz"]))
    cli = np.load(out)
    # the same motion at the same seed; the server runs XLA's optimised code (magjax/testing/browser.py's server_env), this
    # process the suite's compile-fast code, whose float rounding differs by ~1e-6 rad
    np.testing.assert_allclose(served_npz["poses"], cli["poses"], atol=1e-5)
    assert files["bvh"].startswith(b"HIERARCHY") and files["mp4"][4:8] == b"ftyp"
    from magjax.readers.beat2 import load_motion

    np.testing.assert_allclose(joints.reshape(-1, 56, 3), motion_joints(default_body_model(), load_motion(out)), atol=1e-5)


def test_serve_answers_bad_uploads_with_the_clis_line(served, stage2, tmp_path, capsys):
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"this is not audio")
    assert main(["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(bad), "--out", str(tmp_path / "x.npz")]) == 2
    cli_line = capsys.readouterr().err.strip().replace(str(tmp_path) + "/", "")

    async def fn(session):
        out = []
        for data, name, fields in ((bad.read_bytes(), "bad.wav", {}), (b"\0" * (2 << 20), "big.wav", {}),
                                   (b"RIFF", "x.wav", {"speaker": "nobody"})):
            async with _upload(session, data, name, **fields) as res:
                out.append((res.status, (await res.json())["error"]))
        async with session.get("/api/jobs/j99") as res:
            out.append((res.status, (await res.json())["error"]))
        form = aiohttp.FormData()
        form.add_field("audio", b"RIFF", filename="y.wav")
        form.add_field("transcript", "hello there")
        form.add_field("textgrid", b"File type", filename="y.TextGrid")
        async with session.post("/api/jobs", data=form) as res:
            out.append((res.status, (await res.json())["error"]))
        form = aiohttp.FormData()
        form.add_field("audio", b"RIFF" + b"\0" * 100, filename="z.wav")
        form.add_field("transcript", "word " * 60_000)  # 300 KB of text
        async with session.post("/api/jobs", data=form) as res:
            out.append((res.status, (await res.json())["error"]))
        return out

    folders = lambda: sorted(p.name for root in served.tmp.glob("magjax-serve-*") for p in root.iterdir())
    before = folders()
    (s1, e1), (s2, e2), (s3, e3), (s4, e4), (s5, e5), (s6, e6) = _http(served, fn)
    port = int(served.origin.rsplit(":", 1)[1])
    with socket.create_connection(("127.0.0.1", port)) as sock:  # a client gone mid-upload
        head = (f"POST /api/jobs HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nX-Magjax-Token: {served.token}\r\n"
                "Content-Type: multipart/form-data; boundary=b\r\nContent-Length: 900000\r\n\r\n")
        sock.sendall(head.encode() + b'--b\r\nContent-Disposition: form-data; name="audio"; filename="gone.wav"\r\n\r\n'
                     + b"RIFF" + b"\0" * 5000)
        time.sleep(0.5)
    for _ in range(50):
        if folders() == before:
            break
        time.sleep(0.1)
    assert folders() == before  # no refused or abandoned upload leaves its folder behind
    assert s6 == 413 and "the form's transcript is over 256 KB" in e6
    assert s5 == 400 and "give a transcript or a TextGrid, not both" in e5
    assert s1 == 400 and e1 == cli_line, (e1, cli_line)
    assert s2 == 413 and "over the server's limit of 1 MB (--max-upload-mb)" in e2
    assert s3 == 400 and e3.startswith("magjax: error: x.wav")
    assert s4 == 404 and "no job 'j99'" in e4


def test_serve_admits_concurrent_uploads_atomically(served, tiny_corpus):
    """Twenty uploads at once against ``--queue 2``: each is admitted (200) or refused with the queue's line
    (503), never a 500, and every admitted job runs to the end (none stays queued)."""
    _, wav = _paths(tiny_corpus)
    x, _ = soundfile.read(wav, dtype="float32")
    buf = io.BytesIO()
    soundfile.write(buf, x[:16000], 16000, format="WAV", subtype="PCM_16")  # 1 s: quick to generate
    data = buf.getvalue()

    async def fn(session):
        async def one(i):
            async with _upload(session, data, f"burst{i}.wav") as res:
                return res.status, await res.json()

        answers = await asyncio.gather(*(one(i) for i in range(20)))
        jobs = [body["id"] for status, body in answers if status == 200]
        states = {}
        for _ in range(600):
            for job in jobs:
                async with session.get(f"/api/jobs/{job}") as res:
                    states[job] = (await res.json())["state"]
            if all(s in ("done", "failed") for s in states.values()):
                break
            await asyncio.sleep(0.2)
        return answers, states

    answers, states = _http(served, fn)
    statuses = [status for status, _ in answers]
    assert set(statuses) <= {200, 503} and statuses.count(503) >= 1 and statuses.count(200) >= 2, statuses
    assert all("the queue is full (2 uploads waiting, --queue)" in body["error"] for status, body in answers if status == 503)
    assert states and set(states.values()) == {"done"}, states


def _pcm(wav) -> tuple[np.ndarray, bytes]:
    x, rate = soundfile.read(wav, dtype="float32")
    assert rate == 16000
    return x, (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()


async def _stream(ws, pcm: bytes):
    """``pcm`` sent in 20-ms blocks on a started live socket, then ``stop``: (the frames messages, the last message)."""
    for i in range(0, len(pcm), 640):
        await ws.send_bytes(pcm[i: i + 640])
    await ws.send_json({"type": "stop"})
    frames = []
    while (msg := await ws.receive_json(timeout=120))["type"] == "frames":
        frames.append(msg)
    return frames, msg


def test_serve_live_socket_gives_the_streams_frames(served, stage2, tiny_corpus, tmp_path):
    from magjax.generation.stream import stream_to_file
    from magjax.readers.beat2 import load_motion

    _, wav = _paths(tiny_corpus)
    x, pcm = _pcm(wav)
    seconds = 4.0
    pcm = pcm[: int(seconds * 16000) * 2]

    async def fn(session):
        async with session.ws_connect("/ws/live") as ws, session.ws_connect("/ws/live") as other:
            await ws.send_json({"type": "start", "rate": 16000})
            ready = await ws.receive_json()
            refused = await other.receive_json()  # over --max-live 1
            frames, msg = await _stream(ws, pcm)
            return ready, refused, frames, msg

    ready, refused, frames, end = _http(served, fn)
    assert ready == {"type": "ready", "hop": 0.5, "right_context": pytest.approx(0.25, abs=0.02), "face": None, "avatar": None,
                     "avatar_expressions": 1}
    assert refused["type"] == "error" and "--max-live 1" in refused["message"]
    n = int(seconds * 30)
    assert end == {"type": "end", "frames": n}
    assert [f["first"] for f in frames] == list(np.cumsum([0] + [f["n"] for f in frames[:-1]]))
    got = np.concatenate([np.asarray(f["joints"], np.float32) for f in frames]).reshape(n, 56, 3)
    cut = tmp_path / "cut.wav"
    soundfile.write(cut, np.frombuffer(pcm, "<i2").astype(np.float32) / 32768, 16000, subtype="PCM_16")
    stream_to_file(str(stage2 / "mmag"), str(cut), str(tmp_path / "live.npz"), live=LiveConfig(0.25, hop=0.5))
    expected = motion_joints(default_body_model(), load_motion(tmp_path / "live.npz"))
    np.testing.assert_allclose(got, expected, atol=2e-4)  # joints rounded to 0.1 mm on the wire


BAD_CONTROLS = [  # (what the client sends, in order; what the error says)
    (["not json"], "a live control message is JSON"),
    (["[1, 2]"], "a JSON object"),
    (['{"type": "dance"}'], "unknown live message type 'dance'"),
    (['{"type": "start", "rate": "abc"}'], "live rate 'abc'"),
    (['{"type": "start", "rate": 0}'], "live rate 0"),
    (['{"type": "start", "rate": -1}'], "live rate -1"),
    (['{"type": "start", "rate": Infinity}'], "live rate inf"),
    (['{"type": "start", "rate": 16000.5}'], "live rate 16000.5"),
    (['{"type": "start", "speaker": [1]}'], "live speaker [1]"),
    (['{"type": "stop"}'], "stop before start"),
    ([b"\x00\x00"], "audio before start"),
    (['{"type": "start"}', '{"type": "start"}'], "the stream has started already"),
    (['{"type": "start"}', b"\x00" * 641], "a live audio block of 641 bytes"),  # and then silence: said at once
    (['{"type": "start"}', b"\x00" * (2 * 16000 * 11)], "over the server's --live-backlog 10 s"),
]


def test_serve_live_socket_answers_each_bad_message_with_its_line_and_closes(served):
    """Each bad control message or block, on its own connection: an ``error`` with the CLI's one line, then
    the server closes the socket (no reply hangs, no silent death), and the next client is served."""

    async def fn(session):
        out = []
        for sends, _ in BAD_CONTROLS:
            async with session.ws_connect("/ws/live") as ws:
                replies = []
                for item in sends:
                    await (ws.send_bytes(item) if isinstance(item, bytes) else ws.send_str(item))
                while (msg := await ws.receive(timeout=60)).type == aiohttp.WSMsgType.TEXT:
                    replies.append(json.loads(msg.data))
                out.append((replies, msg.type))
        async with session.ws_connect("/ws/live") as ws:  # and the next client gets a stream
            await ws.send_json({"type": "start", "rate": 16000})
            out.append(await ws.receive_json(timeout=60))
        return out

    *answers, after = _http(served, fn)
    for (sends, reason), (replies, end) in zip(BAD_CONTROLS, answers, strict=True):
        assert replies and replies[-1]["type"] == "error" and reason in replies[-1]["message"], (sends[:2], replies)
        message = replies[-1]["message"]
        assert message.startswith("magjax: error: ") and "\n" not in message and message.isprintable(), message
        assert [r["type"] for r in replies[:-1]] in ([], ["ready"]), replies  # nothing but the start's ready before it
        assert end in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING), (sends[:2], end)
    assert after["type"] == "ready"


def test_serve_live_socket_closes_on_a_message_too_big_with_its_line(served):
    """A message over the cap is not read into memory: aiohttp closes the socket with 1009, and the close's
    reason is the magjax line (what the page shows)."""
    from magjax.web.server import MAX_MESSAGE

    async def fn(session):
        async with session.ws_connect("/ws/live") as ws:
            await ws.send_json({"type": "start", "rate": 16000})
            assert (await ws.receive_json(timeout=60))["type"] == "ready"
            await ws.send_bytes(b"\x00" * (MAX_MESSAGE + 2))
            msg = await ws.receive(timeout=60)
            return msg.type, msg.data, msg.extra

    kind, code, reason = _http(served, fn)
    assert kind == aiohttp.WSMsgType.CLOSE and code == 1009, (kind, code)
    assert reason.startswith("magjax: error: a live message over 512 KiB"), reason


# ----------------------------------------------------------------------------------------- in a real browser
@pytest.fixture(scope="module")
def browser(tiny_corpus):
    require_browser()  # skips saying how to install Chromium; fails instead under the README's test command (CI)
    driver = chromium(fake_audio=_paths(tiny_corpus)[1])
    yield driver
    driver.quit()


def _png_pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def test_page_draws_the_motions_in_3d_and_the_arms_move(browser, tiny_corpus):
    npz, wav = _paths(tiny_corpus)
    with ServerProcess("view", npz, npz, "--audio", wav, "--names", "generated,ground truth") as server:
        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready && window.magjax.framesDrawn > 2")
        assert browser.execute_script("return document.getElementById('error').hidden") is True
        canvas = browser.find_element("css selector", "#view canvas")
        still = _png_pixels(canvas.screenshot_as_png)
        background = still[2, 2]
        drawn = np.abs(still - background).sum(-1) > 30
        assert drawn.mean() > 0.01, drawn.mean()  # skeletons and floor, not a blank canvas
        browser.find_element("id", "play").click()
        wait_for(browser, "window.magjax.frame > 3")
        a = _png_pixels(canvas.screenshot_as_png)
        time.sleep(1.0)
        b = _png_pixels(canvas.screenshot_as_png)
        moved = np.abs(a - b).sum(-1) > 30
        assert moved.sum() > 200, moved.sum()
        rows, cols = np.nonzero(moved)
        height = a.shape[0]
        assert rows.min() < 0.6 * height  # what moved is up in the figures (the arms), not only the floor
        audio_t, frame = browser.execute_script("return [document.getElementById('audio').currentTime, window.magjax.frame]")
        assert audio_t > 0.5 and abs(frame - audio_t * 30) <= 6, (audio_t, frame)  # drawn in sync with the sound
        metrics = browser.execute_script("return Array.from(document.querySelectorAll('#metrics tbody tr'))"
                                         ".map(r => Array.from(r.children).map(c => c.textContent))")
        assert [r[0] for r in metrics] == ["generated", "ground truth"] and all(float(r[2]) >= 0 for r in metrics)


def test_page_draws_the_face_mesh_with_its_expressions(browser, tiny_corpus, smplx_model_file):
    """``magjax view --smplx-model``: each figure's head is the model's head mesh, its morph influences the frame's
    expression coefficients and its bones the frame's head and jaw rotations, changing as the motion plays."""
    from magjax.readers.beat2 import load_motion

    npz, wav = _paths(tiny_corpus)
    e = load_motion(npz).expressions
    with ServerProcess("view", npz, "--audio", wav, "--smplx-model", str(smplx_model_file)) as server:
        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready && window.magjax.framesDrawn > 2")
        assert browser.execute_script("return document.getElementById('error').hidden") is True
        state = "const f = window.magjax.figures[0].faceMesh; return f && [window.magjax.frame, Array.from(f.morphTargetInfluences)," \
                " f.skeleton.bones[1].quaternion.toArray(), f.visible, window.magjax.figures[0].head.visible]"
        frame, weights, jaw, shown, sphere = browser.execute_script(state)
        assert shown and not sphere and len(weights) == 10
        np.testing.assert_allclose(weights, e[frame, :10], atol=1e-6)
        browser.find_element("id", "play").click()
        wait_for(browser, "window.magjax.frame > 20")
        later, weights2, _, _, _ = browser.execute_script(state)
        np.testing.assert_allclose(weights2, e[later, :10], atol=1e-6)
        assert np.abs(np.asarray(weights2) - weights).max() > 1e-3
        # the jaw is shut in the clip's pauses (frame 0 among them): it turns once the speech opens it
        bone = "window.magjax.figures[0].faceMesh.skeleton.bones[1].quaternion"
        wait_for(browser, f"Math.abs({bone}.x - {jaw[0]}) + Math.abs({bone}.y - {jaw[1]}) + Math.abs({bone}.z - {jaw[2]}) > 1e-4",
                 timeout=15)


def test_serve_live_draws_the_face_on_the_head_mesh(browser, stage2, tiny_corpus, smplx_model_file, tmp_path):
    """``magjax serve --smplx-model``: the live socket's ``ready`` names the coefficients it sends, each ``frames``
    message carries the frames' face track (head and jaw quaternions, coefficients), exactly what the same stream
    written to a file gives; the page's live figure draws its head as the model's mesh, moved by that track."""
    from magjax.body import resolve_body_model
    from magjax.generation.stream import stream_to_file
    from magjax.readers.beat2 import load_motion
    from magjax.web.face_mesh import face_track

    _, wav = _paths(tiny_corpus)
    _, pcm = _pcm(wav)
    pcm = pcm[: 2 * 16000 * 2]  # two seconds

    async def fn(session):
        async with session.ws_connect("/ws/live") as ws:
            await ws.send_json({"type": "start", "rate": 16000})
            ready = await ws.receive_json(timeout=60)
            return ready, (await _stream(ws, pcm))[0]

    with ServerProcess("serve", "--checkpoint", str(stage2 / "mmag"), "--smplx-model", str(smplx_model_file)) as server:
        ready, frames = _http(server, fn)
        assert ready["face"] == 10  # the test model's expression directions
        got = np.concatenate([np.asarray(f["face"], np.float32) for f in frames]).reshape(60, 18)
        cut = tmp_path / "cut.wav"
        soundfile.write(cut, np.frombuffer(pcm, "<i2").astype(np.float32) / 32768, 16000, subtype="PCM_16")
        stream_to_file(str(stage2 / "mmag"), str(cut), str(tmp_path / "live.npz"), live=LiveConfig(0.25, hop=0.5))
        m = load_motion(tmp_path / "live.npz")
        expected = face_track(resolve_body_model(str(smplx_model_file)), m.poses, None, m.expressions, 10)
        np.testing.assert_allclose(got, expected, atol=2e-5)  # rounded to 1e-5 on the wire
        assert np.abs(np.diff(got[:, :4], axis=0)).max() > 1e-4  # the head turns

        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready")
        browser.find_element("id", "live-start").click()
        wait_for(browser, "window.magjax.live && window.magjax.live.next > 20", timeout=60)
        state = "const f = window.magjax.scene.figures[0], l = window.magjax.live, t = l.next - 1;" \
                " return [!!f.faceMesh, f.head.visible, Array.from(f.faceMesh.skeleton.bones[0].quaternion.toArray())," \
                " Array.from(l.face.subarray(t * 18, t * 18 + 4)), f.faceMesh.morphTargetInfluences.length]"
        mesh, sphere, drawn, sent, weights = browser.execute_script(state)
        browser.find_element("id", "live-stop").click()
        assert mesh and not sphere and weights == 10
        np.testing.assert_allclose(drawn, sent, atol=1e-6)  # the head bone turned by the frame drawn
        assert browser.execute_script("return document.getElementById('error').hidden") is True


def test_page_shows_a_name_holding_markup_as_text(browser, tiny_corpus):
    """``--names`` is any text: markup in it is shown, never parsed (no element made, no script run)."""
    npz, _ = _paths(tiny_corpus)
    name = '<img src=x onerror="window.pwned=1"><b>bold</b>'
    with ServerProcess("view", npz, "--names", name) as server:
        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready")
        cell, label, made, pwned = browser.execute_script(
            "const t = document.querySelector('#metrics tbody td'); return [t.textContent,"
            " document.querySelector('#labels span').textContent, document.querySelectorAll('#metrics img, #labels img, b').length,"
            " window.pwned === undefined ? null : window.pwned]")
    assert cell == name and label == name and made == 0 and pwned is None


@pytest.mark.parametrize("rate", [44100, 48000])
def test_page_live_microphone_draws_frames_and_shows_the_latency(browser, served, rate):
    """The microphone at the AudioContext's rate (44.1 and 48 kHz; the server resamples what it is told)."""
    browser.get(served.url)
    wait_for(browser, "window.magjax && window.magjax.ready")
    browser.execute_script(f"window.magjax.liveRate = {rate};")
    browser.find_element("id", "live-start").click()
    wait_for(browser, "window.magjax.live && window.magjax.live.latencies.length > 30", timeout=60)
    text = browser.find_element("id", "latency").text
    frames = browser.execute_script("return window.magjax.live.received")
    browser.find_element("id", "live-stop").click()
    # the server answers the stop once the audio that waits is through, then closes: the next test's stream may start
    wait_for(browser, "window.magjax.live.ws.readyState === WebSocket.CLOSED", timeout=120)
    assert frames >= 30 and "p50" in text and "ms" in text, text
    latencies, of, server, skipped, offset = browser.execute_script(
        "const l = window.magjax.live; return [l.latencies, l.latencyFrames, l.serverLatencies, l.skipped, l.clockOffset]")
    assert 0 < np.median(latencies) < 5000, latencies[:10]
    # from the worklet's capture stamp: a drawn frame's latency holds its own server part (push to frames out)
    inside = [page - 1000 * server[f] for page, f in zip(latencies, of, strict=True) if f < len(server)]
    assert len(inside) > 30 and np.median(inside) >= 0, (np.median(latencies), np.median(server))
    assert np.isfinite(offset) and isinstance(skipped, int) and skipped >= 0
    # the stamp of frame 0's last sample (534 samples in): 106 samples before the end of the block that holds it
    assert browser.execute_script("return window.magjax.live.rate") == rate
    at = browser.execute_script("const l = window.magjax.live; l.rate = 16000; l.marks = [[320, 0.02], [640, 0.04]];"
                                " l.clockOffset = 1000; return [l.capturedAt(0), l.capturedAt(1)];")
    assert at[0] == pytest.approx(1000 * (0.04 - 106 / 16000) + 1000) and at[1] is None  # frame 1's audio not all sent
    assert browser.execute_script("return document.getElementById('error').hidden") is True


def test_page_live_start_rejects_when_the_socket_fails_before_ready(browser, tiny_corpus):
    """A live start whose socket fails before the server is ready (here ``magjax view``, which has no live
    stream) ends with an error, not a promise that never settles, and releases the microphone."""
    npz, _ = _paths(tiny_corpus)
    with ServerProcess("view", npz) as server:
        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready")
        browser.set_script_timeout(30)
        message, tracks = browser.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "import('/static/live.js').then(async (m) => {"
            "  const c = new m.LiveClient(window.magjax.scene, window.magjax.info.skeleton,"
            "    {speaker: null, onError: () => {}, onStatus: () => {}, draw: () => {}});"
            "  try { await c.start(); done(['started', null]); }"
            "  catch (e) { c.stop(); done([e.message, c.media.getTracks().map((t) => t.readyState)]); }"
            "});")
    assert message.startswith("magjax: error: the ") and "live connection" in message, message
    assert tracks and set(tracks) == {"ended"}


def test_page_live_start_rejects_when_the_server_dies_mid_start(browser, tiny_corpus):
    """The server frozen (SIGSTOP) once the page is up, the start's socket opened against it (its handshake
    hanging), then the server killed: the start rejects with the connection's error and frees the microphone.
    (The worklet's module, which the frozen server cannot send, is taken as loaded: the start never gets to
    the node that uses it.)"""
    npz, _ = _paths(tiny_corpus)
    with ServerProcess("view", npz) as server:
        browser.get(server.url)
        wait_for(browser, "window.magjax && window.magjax.ready")
        browser.set_script_timeout(30)
        browser.execute_async_script("const done = arguments[arguments.length - 1];"
                                     "import('/static/live.js').then((m) => { window.__live = m; done(); });")
        os.kill(server.proc.pid, signal.SIGSTOP)
        try:
            browser.execute_script(
                "window.__start = null; AudioWorklet.prototype.addModule = () => Promise.resolve();"
                "const c = new window.__live.LiveClient(window.magjax.scene, window.magjax.info.skeleton,"
                "  {speaker: null, onError: () => {}, onStatus: () => {}, draw: () => {}});"
                "window.__client = c;"
                "c.start().then(() => { window.__start = ['started', null]; },"
                "  (e) => { c.stop(); window.__start = [e.message, c.media.getTracks().map((t) => t.readyState)]; });")
            wait_for(browser, "window.__client && window.__client.ws && window.__client.ws.readyState === 0", timeout=30)
            assert browser.execute_script("return window.__start") is None  # still waiting on the frozen server
        finally:
            os.kill(server.proc.pid, signal.SIGKILL)
        wait_for(browser, "window.__start !== null", timeout=60)
        message, tracks = browser.execute_script("return window.__start")
    assert message.startswith("magjax: error: the ") and "live connection" in message, message
    assert tracks and set(tracks) == {"ended"}


def test_page_generates_an_upload_and_plays_it(browser, served, tiny_corpus):
    _, wav = _paths(tiny_corpus)
    browser.get(served.url)
    wait_for(browser, "window.magjax && window.magjax.ready")
    browser.find_element("id", "audio-file").send_keys(wav)
    browser.find_element("id", "submit").click()
    links = wait_for(browser, "Array.from(document.querySelectorAll('#downloads a')).map(a => a.textContent)", timeout=180)
    assert links == ["npz", "bvh", "mp4"]
    wait_for(browser, "window.magjax.figures.length === 1 && window.magjax.figures[0].frames === 360")
    first = wait_for(browser, "window.magjax.playing && window.magjax.frame > 0 && window.magjax.frame")
    time.sleep(0.5)
    assert browser.execute_script("return window.magjax.frame") > first  # the result plays
    assert browser.execute_script("return document.getElementById('error').hidden") is True
    assert CLIP in browser.find_element("id", "labels").text


def test_page_shows_a_bad_uploads_error(browser, served, tmp_path):
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"this is not audio")
    browser.get(served.url)
    wait_for(browser, "window.magjax && window.magjax.ready")
    browser.find_element("id", "audio-file").send_keys(str(bad))
    browser.find_element("id", "submit").click()
    message = wait_for(browser, "!document.getElementById('error').hidden && document.getElementById('error').textContent")
    assert message.startswith("magjax: error: bad.wav: not a readable audio file"), message


def test_a_run_that_requires_the_browser_fails_without_it(tmp_path):
    """With ``$MAGJAX_REQUIRE_BROWSER`` set (the README's test command, CI) and no Chromium on PATH, a test
    whose fixture asks for the browser fails with the install line; without it, the same test skips with it."""
    import os
    import subprocess
    import sys

    (tmp_path / "test_needs_browser.py").write_text(
        "from magjax.testing.browser import require_browser\n\ndef test_page():\n    require_browser()\n")
    env = {**os.environ, "PATH": os.path.dirname(sys.executable)}  # this Python; no chromium or chromedriver
    args = [sys.executable, "-m", "pytest", "-q", "-n0", "-p", "no:cacheprovider", "-rs", "test_needs_browser.py"]
    required = subprocess.run(args, env={**env, REQUIRE: "1"}, cwd=tmp_path, capture_output=True, text=True)
    assert required.returncode == 1 and "1 failed" in required.stdout and "no Chromium on PATH" in required.stdout, required.stdout[-3000:]
    plain = subprocess.run(args, env={**env, REQUIRE: "0"}, cwd=tmp_path, capture_output=True, text=True)
    assert plain.returncode == 0 and "1 skipped" in plain.stdout and "install_chromium.sh" in plain.stdout, plain.stdout[-3000:]


def test_browser_tests_say_how_to_install_chromium(monkeypatch):
    import importlib.util
    import sys
    import types

    if importlib.util.find_spec("selenium") is None:  # the line for a missing selenium comes first; here, the next one
        monkeypatch.setitem(sys.modules, "selenium", types.ModuleType("selenium"))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    reason = missing_browser()
    assert reason is not None and "apt-get install chromium chromium-driver" in reason and "chromium-chromedriver" in reason
    assert "\n" not in reason.strip() and reason.isprintable()  # one printable line
