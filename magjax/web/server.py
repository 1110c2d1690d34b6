"""The local web server of ``magjax view`` and ``magjax serve``: the viewer page, the motions as joint
positions, and (``serve``) uploads, job progress, downloads and the live WebSocket.

Built on aiohttp: one well-kept package holds the HTTP server, static files (with path traversal refused),
multipart uploads with a size limit, WebSockets and graceful shutdown; starlette would need uvicorn,
python-multipart and a WebSocket library beside it for the same. Nothing but the page's own files
(``magjax/web/static``) and the motions and uploads the server holds is served.

Routes: ``/`` the page; ``/static/...`` its files; ``GET /api/info`` (mode, skeleton, motions, speakers);
``GET /api/motions/{id}/joints`` ([T, 56, 3] float32: the 55 joints and the chin, little-endian); ``GET /api/motions/{id}/audio``;
with ``--smplx-model``, ``GET /api/face_mesh`` and ``GET /api/motions/{id}/face`` (``magjax.web.face_mesh``);
``POST /api/jobs`` (multipart: ``audio``, optional ``transcript`` text, ``textgrid`` file, ``speaker``);
``GET /api/jobs/{id}``; ``GET /api/jobs/{id}/{motion.npz|motion.bvh|motion.mp4}``; ``GET /ws/live`` (a
WebSocket: a JSON ``start`` message, then binary 16-bit PCM blocks; JSON ``frames`` messages back).
Errors are JSON ``{"error": "magjax: error: ..."}`` with status 400 (the CLI's line), 403 (refused by
``magjax.web.access``: a foreign Host or Origin, no token or another launch's), 404, 408 (an upload's body stalled),
413 (an upload over ``--max-upload-mb``, refused from its ``Content-Length`` before it is read) or 503 (the queue
full). Every response carries the page's Content-Security-Policy (``magjax.web.access.page_policy``).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
import os
import shutil
import signal
import tempfile
import time

from aiohttp import WSCloseCode, WSMsgType, web

from magjax.core.conventions import FPS
from magjax.core.errors import DataError, MagjaxError, ModelFileError
from magjax.output.avatar import load_avatar
from magjax.output.glb import glb_bytes
from magjax.web.access import Access, guard, page_policy
from magjax.web.motions import MotionStore, NotHeld, expression_names, skeleton_info
from magjax.web.studio import LiveSession, QueueFull

log = logging.getLogger(__name__)

STATIC = os.path.join(os.path.dirname(__file__), "static")
STORE, STUDIO, SOCKETS = web.AppKey("store", MotionStore), web.AppKey("studio", object), web.AppKey("sockets", set)
ACCESS = web.AppKey("access", Access)
DROPS = web.AppKey("drops", dict)  # dropped avatars: their folder, the lock one load holds, the file in use, timeouts
MAX_AVATAR_MB = 100.0  # a dropped avatar's largest size on magjax view (magjax serve: --max-upload-mb)
MAX_DROPS = 2  # avatar drops being received or loaded at once (more: 503)
#: an upload's body: the longest wait for its next bytes, and the longest it may take in all (seconds)
RECEIVE_IDLE_S, RECEIVE_DEADLINE_S = 20.0, 600.0


def _error(message: str, status: int = 400) -> web.Response:
    return web.json_response({"error": f"magjax: error: {message}"}, status=status)


class UploadTooLarge(DataError):
    """An upload over the server's ``--max-upload-mb``."""


class UploadStalled(DataError):
    """An upload whose body stopped coming, or came too slowly (HTTP 408)."""


@web.middleware
async def _errors(request, handler):
    """A ``MagjaxError`` is the one-line message (400; 404 for what the server does not hold; 413 for an
    upload over the limit; 503 when the queue is full)."""
    try:
        return await handler(request)
    except UploadTooLarge as exc:
        return _error(str(exc), 413)
    except UploadStalled as exc:
        return _error(str(exc), 408)
    except QueueFull as exc:
        return _error(str(exc), 503)
    except NotHeld as exc:
        return _error(str(exc), 404)
    except MagjaxError as exc:
        return _error(str(exc), 400)


async def index(request):
    """GET /: the page."""
    return web.FileResponse(os.path.join(STATIC, "index.html"))


async def info(request):
    """GET /api/info: the mode, skeleton, motions, face mesh, avatar (and in serve mode the speakers and limits)."""
    studio = request.app[STUDIO]
    store = request.app[STORE]
    out = {"mode": "serve" if studio else "view", "skeleton": skeleton_info(), "motions": store.infos(),
           "face_mesh": store.head.info() if store.head is not None else None,
           "avatar": _current_avatar(request.app)}
    if studio:
        out["speakers"] = [{"id": s.id, "name": s.name} for s in studio.speakers.speakers]
        out["limits"] = {"max_upload_mb": studio.cfg.max_upload_mb, "queue": studio.cfg.queue, "max_live": studio.cfg.max_live}
        live = studio.cfg.live
        out["live"] = {"hop": live.hop, "right_context": live.right_context, "hubert_context": live.hubert_context}
    return web.json_response(out)


def _floats(array, **headers) -> web.Response:
    """A per-frame float32 array [T, ...] as little-endian bytes, its frame count in ``X-Frames``."""
    return web.Response(body=array.astype("<f4").tobytes(), content_type="application/octet-stream",
                        headers={"X-Frames": str(len(array)), **headers})


async def joints(request):
    """GET /api/motions/{id}/joints: the joint positions [T, 55, 3] as float32 bytes, the frame rate in X-Fps."""
    motion = request.app[STORE].get(request.match_info["id"])
    return _floats(motion.joints, **{"X-Fps": str(motion.fps)})


async def face(request):
    """GET /api/motions/{id}/face: the head mesh's track per frame (head and jaw quaternions, then the
    expression coefficients) as float32 bytes."""
    motion = request.app[STORE].get(request.match_info["id"])
    if motion.face is None:
        raise NotHeld(f"no face with motion {request.match_info['id']}: start the server with --smplx-model to draw faces")
    return _floats(motion.face)


def _current_avatar(app) -> dict | None:
    """``avatar_info`` of the avatar in use, named as the user's file (a dropped one's name, not the server's copy)."""
    store, drops = app[STORE], app[DROPS]
    if store.avatar is None:
        return None
    info = avatar_info(store.avatar, store.head)
    return {**info, "name": drops["name"]} if drops.get("file") == store.avatar.path else info


def avatar_info(avatar, head=None) -> dict:
    """What the page needs of the avatar: its node count, the nodes a track rotates (``moving``, in the track's order),
    the hips node, its kind and file name, the VRM expressions its tracks carry (after the hips; more with the server's
    head mesh)."""
    return {"nodes": len(avatar.names), "moving": [int(i) for i in avatar.moving], "hips": avatar.bones["hips"],
            "kind": avatar.kind, "name": os.path.basename(avatar.path),
            "url": "/api/avatar", "expressions": expression_names(head)}


async def avatar_file(request):
    """GET /api/avatar: the avatar as one glTF binary (a .gltf's files packed in)."""
    avatar = request.app[STORE].avatar
    if avatar is None:
        raise NotHeld("no avatar: start the server with --avatar FILE.vrm (or a Mixamo-named .glb)")
    if avatar.path.lower().endswith(".gltf"):  # its files packed as one GLB: the page fetches nothing else
        return web.Response(body=glb_bytes(json.dumps(avatar.document, separators=(",", ":")), avatar.blob),
                            headers={"Content-Type": "model/gltf-binary"})
    return web.FileResponse(avatar.path, headers={"Content-Type": "model/gltf-binary"})


async def drop_avatar(request):
    """``POST /api/avatar`` (the file as the body, its name in ``X-Filename``): the humanoid every motion moves on from
    now on; not a humanoid, too large (a ``Content-Length`` over the limit is refused before any byte is read), too
    slow to arrive, or more than ``MAX_DROPS`` in progress: one line, the previous avatar kept. The body is received
    without holding the avatar lock; only the load and the swap hold it."""
    drops, store, studio = request.app[DROPS], request.app[STORE], request.app[STUDIO]
    name = os.path.basename(request.headers.get("X-Filename", ""))
    ext = os.path.splitext(name)[1].lower()
    if ext not in (".vrm", ".glb"):
        raise DataError(f"{name or 'the dropped file'}: an avatar is a .vrm (VRM 0.x / 1.0) or a .glb (Mixamo bone names)")
    limit_mb = studio.cfg.max_upload_mb if studio is not None else MAX_AVATAR_MB
    limit = int(limit_mb * 2**20)
    too_large = UploadTooLarge(f"{name}: over the server's limit of {limit_mb:g} MB for an avatar")
    if request.content_length is not None and request.content_length > limit:
        raise too_large
    if drops["busy"] >= MAX_DROPS:
        raise QueueFull(f"{drops['busy']} avatars are being received or loaded: drop this one again when they are shown")
    drops["busy"] += 1
    drops["count"] += 1
    path = os.path.join(drops["folder"], f"avatar-{drops['count']}{ext}")
    try:
        await _receive(request.content.readany, path, limit, too_large, drops["timeouts"])
        async with drops["lock"]:
            load = functools.partial(load_avatar, path, max_bytes=limit)
            try:
                avatar = await asyncio.get_running_loop().run_in_executor(None, load)
            except ModelFileError as exc:  # the line names the file the user dropped
                raise ModelFileError(str(exc).replace(path, name)) from None
            old, drops["file"], drops["name"] = drops.get("file"), path, name
            store.set_avatar(avatar)
            if old and os.path.exists(old):
                os.remove(old)
    except BaseException:
        if os.path.exists(path):
            os.remove(path)
        raise
    finally:
        drops["busy"] -= 1
    return web.json_response({"avatar": {**avatar_info(avatar, store.head), "name": name}})


async def _receive(read, path: str, limit: int, too_large: Exception, timeouts: tuple[float, float]) -> None:
    """Write an upload's bytes (``read()``: the next chunk, ``b""`` at the end) to ``path``; past ``limit`` bytes
    ``too_large`` is raised, and ``UploadStalled`` when no bytes come for ``timeouts[0]`` seconds or the whole takes
    longer than ``timeouts[1]``. The caller removes ``path`` on failure."""
    idle, deadline = timeouts
    loop = asyncio.get_running_loop()
    end, size = loop.time() + deadline, 0
    with open(path, "wb") as fh:
        while True:
            wait = min(idle, end - loop.time())
            try:
                if wait <= 0:
                    raise TimeoutError
                chunk = await asyncio.wait_for(read(), wait)
            except TimeoutError:
                raise UploadStalled(f"the upload stalled after {size / 2**20:.1f} MB (no bytes for {idle:g} s, or over "
                                    f"{deadline:g} s in all): send it again on a steadier connection") from None
            if not chunk:
                return
            size += len(chunk)
            if size > limit:
                raise too_large
            fh.write(chunk)


async def avatar_motion(request):
    """GET /api/motions/{id}/avatar: the motion retargeted onto the avatar (the moving nodes' rotations, the hips'
    translation, the expressions) as float32 bytes."""
    store = request.app[STORE]
    track = await asyncio.get_running_loop().run_in_executor(None, store.avatar_track, request.match_info["id"])
    return _floats(track)


async def face_mesh(request):
    """GET /api/face_mesh: the head mesh's arrays (``HeadMesh.to_bytes``)."""
    head = request.app[STORE].head
    if head is None:
        raise NotHeld("no face mesh: start the server with --smplx-model to draw faces")
    return web.Response(body=head.to_bytes(), content_type="application/octet-stream")


async def audio(request):
    """GET /api/motions/{id}/audio: the motion's wav."""
    motion = request.app[STORE].get(request.match_info["id"])
    if not motion.audio:
        raise NotHeld(f"no audio with motion {request.match_info['id']}")
    return web.FileResponse(motion.audio)


# ---------------------------------------------------------------------------------------------- serve only
def _studio(request):
    studio = request.app[STUDIO]
    if studio is None:
        raise NotHeld("magjax view serves motions only: generation needs magjax serve --checkpoint RUN")
    return studio


async def submit(request):
    """POST /api/jobs: a multipart upload (audio, optional transcript, speaker, seed) queued for generation; 413 past
    the size limit, 503 when the queue is full."""
    studio = _studio(request)
    limit = int(studio.cfg.max_upload_mb * 2**20)
    if request.content_length is not None and request.content_length > limit + 2**16:  # the form's own fields
        raise _too_large(request.content_length, studio)
    reader = await request.multipart()
    job, fields = None, {}
    try:
        async for part in reader:
            if part.name == "audio" and part.filename is not None and job is None:
                job = studio.new_job(part.filename)
                await _save(part, job.audio, limit, studio, request.app[DROPS]["timeouts"])
            elif part.name == "textgrid" and part.filename:
                if job is None:
                    raise DataError("send the audio before its TextGrid")
                job.textgrid = os.path.join(job.folder, "words.TextGrid")
                await _save(part, job.textgrid, limit, studio, request.app[DROPS]["timeouts"])
            elif part.name in ("transcript", "speaker"):
                fields[part.name] = (await _text(part)).strip() or None
        if job is None:
            raise DataError("no audio in the upload: choose a wav (or flac/ogg) file")
        job.transcript, job.speaker = fields.get("transcript"), fields.get("speaker")
        if job.transcript and job.textgrid:
            raise DataError("give a transcript or a TextGrid, not both (the TextGrid already holds the words)")
    except BaseException:  # a bad upload, aiohttp's own refusals, the client gone mid-upload: nothing is kept
        if job is not None:
            studio.discard(job.audio)
        raise
    return web.json_response(await studio.submit(job))


MAX_FIELD = 2**18  # bytes of a form's text field (an hour of speech is ~60 KB of words)


async def _text(part) -> str:
    """A text field of the upload form, refused past ``MAX_FIELD`` bytes (read in chunks: never all held)."""
    data = bytearray()
    while chunk := await part.read_chunk():
        data += chunk
        if len(data) > MAX_FIELD:
            raise UploadTooLarge(f"the form's {part.name} is over {MAX_FIELD // 2**10} KB: give a shorter one (or a TextGrid file)")
    try:
        return data.decode(part.get_charset(default="utf-8"))
    except (UnicodeDecodeError, LookupError):
        raise DataError(f"the form's {part.name} is not UTF-8 text") from None


def _too_large(size: int | None, studio) -> UploadTooLarge:
    what = "the upload" if size is None else f"the upload is {size / 2**20:.1f} MB,"
    return UploadTooLarge(f"{what} over the server's limit of {studio.cfg.max_upload_mb:g} MB (--max-upload-mb)")


async def _save(part, path: str, limit: int, studio, timeouts: tuple[float, float]) -> None:
    """Write one uploaded file to ``path`` (``_receive``: past ``limit`` bytes, or stalled, refused with the job's
    folder removed)."""
    try:
        await _receive(part.read_chunk, path, limit, _too_large(None, studio), timeouts)
    except BaseException:
        studio.discard(path)
        raise


async def job_status(request):
    """GET /api/jobs/{id}: the job's state, progress, queue position and downloads."""
    return web.json_response(_studio(request).job_info(request.match_info["id"]))


async def download(request):
    """GET /api/jobs/{id}/{file}: one of a finished job's files."""
    path = await _studio(request).download(request.match_info["id"], request.match_info["file"])
    return web.FileResponse(path, headers={"Content-Disposition": f"attachment; filename={os.path.basename(path)}"})


MAX_MESSAGE = 2**19  # bytes of one socket message: a live block is 20 ms (640 bytes at 16 kHz)
TOO_BIG = f"magjax: error: a live message over {MAX_MESSAGE // 1024} KiB: send the PCM in blocks (20 ms is 640 bytes)"


class _LiveSocket(web.WebSocketResponse):
    """aiohttp's socket, whose close for a message over ``max_msg_size`` (code 1009, which aiohttp sends
    without a reason) carries the magjax line as its reason (under the protocol's 123 bytes)."""

    async def close(self, *, code: int = WSCloseCode.OK, message: bytes = b"", drain: bool = True) -> bool:
        if code == WSCloseCode.MESSAGE_TOO_BIG and not message:
            message = TOO_BIG.encode()
        return await super().close(code=code, message=message, drain=drain)


def control(text: str) -> dict:
    """A live socket's JSON control message, checked: ``{"type": "start", "speaker": ..., "rate": Hz}`` or
    ``{"type": "stop"}``; anything else a ``DataError`` naming what was wrong."""
    try:
        data = json.loads(text)
    except ValueError:
        raise DataError('a live control message is JSON, {"type": "start", "rate": 16000} or {"type": "stop"}: '
                        f"got {text[:40]!r}") from None
    if not isinstance(data, dict):
        raise DataError(f'a live control message is a JSON object with a "type": got a {type(data).__name__}')
    if data.get("type") not in ("start", "stop"):
        raise DataError(f'unknown live message type {data.get("type")!r}: send "start", then binary 16-bit PCM, then "stop"')
    if data["type"] == "start":
        rate = data.get("rate", 16000)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate != int(rate) \
                or not 8000 <= rate <= 192000:
            raise DataError(f"live rate {rate!r}: give the microphone's sample rate in Hz, a whole number from 8000 to 192000")
        data["rate"] = int(rate)
        if data.get("speaker") is not None and not isinstance(data["speaker"], (str, int)):
            raise DataError(f"live speaker {data['speaker']!r}: give a speaker id or name")
    return data


async def live(request):
    """One live stream per connection: ``{"type": "start", "speaker": ..., "rate": 16000}``, then binary
    16-bit mono PCM blocks, then ``{"type": "stop"}``; the server answers ``ready``, ``frames`` (``first``,
    ``n``, ``joints`` [n x 56 x 3] flat, ``server_latency`` seconds per frame; with ``--smplx-model`` ``face``
    [n x (8 + E)] flat, ``face_mesh.face_track``, E in ``ready``'s ``face``; with an avatar ``avatar`` [n x (4 M + 3 + X)]
    flat, ``motions.avatar_track``, M and X in ``ready``'s ``avatar`` and ``avatar_expressions``), ``end`` or ``error`` (the
    CLI's one line; the socket is then closed). A message over 512 KiB closes the socket (code 1009, the reason the
    CLI's line); audio more
    than ``--live-backlog`` seconds ahead of the stream is refused."""
    studio = _studio(request)
    ws = _LiveSocket(heartbeat=30, max_msg_size=MAX_MESSAGE)
    await ws.prepare(request)
    if studio.live >= studio.cfg.max_live:
        await ws.send_json({"type": "error", "message": f"magjax: error: {studio.live} live stream(s) already running, the "
                            f"server's limit (--max-live {studio.cfg.max_live}): close one, or restart with a higher limit"})
        await ws.close()
        return ws
    studio.live += 1  # given back by _live before it closes the socket: the next client may start at once
    request.app[SOCKETS].add(ws)
    try:
        await _live(ws, studio)
    finally:
        request.app[SOCKETS].discard(ws)
    return ws


async def _live(ws, studio) -> None:
    loop = asyncio.get_running_loop()
    session, pending, busy, rate = None, [], None, 16000

    async def run(finish: bool = False):
        try:
            while pending or finish:  # blocks that came while the last ones were pushed go in next, together
                blocks = pending[:]
                pending.clear()
                msg = await loop.run_in_executor(session.pool, session.feed, blocks, finish)
                finish = False
                if msg is not None and not ws.closed:
                    await ws.send_json(msg)
        except MagjaxError as exc:  # said and closed now, not when the client next speaks
            if not ws.closed:
                await ws.send_json({"type": "error", "message": f"magjax: error: {exc}"})
                await ws.close()
            raise

    try:
        async for msg in ws:
            if busy is not None and busy.done():
                busy.result()  # a failed push (a MagjaxError) ends the stream here with its line
                busy = None
            if msg.type == WSMsgType.TEXT:
                data = control(msg.data)
                if data["type"] == "start":
                    if session is not None:
                        raise DataError("the stream has started already: one start per connection (stop, then open another)")
                    rate = data["rate"]
                    stream = await loop.run_in_executor(None, studio.new_stream, data.get("speaker"), rate)
                    session = LiveSession(studio, stream)
                    head = studio.store.head
                    await ws.send_json({"type": "ready", "hop": stream.hop / FPS, "right_context": stream.right / FPS,
                                        "face": head.num_expressions if head is not None else None,
                                        "avatar": len(session.avatar.moving) if session.avatar is not None else None,
                                        "avatar_expressions": len(expression_names(studio.store.head))})
                else:
                    if session is None:
                        raise DataError('stop before start: send {"type": "start", "rate": 16000} first')
                    if busy is not None:
                        await busy
                    await run(finish=True)
                    await ws.send_json({"type": "end", "frames": session.sent})
                    break
            elif msg.type == WSMsgType.BINARY:
                if session is None:
                    raise DataError('audio before start: send {"type": "start", "rate": 16000} first, then the PCM blocks')
                if len(msg.data) % 2:
                    raise DataError(f"a live audio block of {len(msg.data)} bytes: send 16-bit PCM (2 bytes a sample)")
                pending.append((msg.data, time.perf_counter()))
                waiting = sum(len(b) for b, _ in pending) / 2 / rate
                if waiting > studio.cfg.live_backlog:
                    raise DataError(f"{waiting:.1f} s of live audio waiting for the stream, over the server's "
                                    f"--live-backlog {studio.cfg.live_backlog:g} s: send audio at speaking speed")
                if busy is None:
                    busy = loop.create_task(run())
    except MagjaxError as exc:
        if not ws.closed:
            await ws.send_json({"type": "error", "message": f"magjax: error: {exc}"})
    except Exception as exc:  # a bug, not the client's: said once, logged with its traceback, the socket closed
        log.exception("live stream failed")
        if not ws.closed:
            await ws.send_json({"type": "error", "message": f"magjax: error: the live stream failed ({type(exc).__name__}: {exc})"})
    finally:
        if busy is not None and not busy.done():
            busy.cancel()
        if busy is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await busy  # retrieved, whatever it ended with
        if session is not None:
            session.close()
        studio.live -= 1
        await ws.close()


# ---------------------------------------------------------------------------------------------- the app
def build_app(store: MotionStore, studio=None, *, access: Access,
              receive_timeouts: tuple[float, float] = (RECEIVE_IDLE_S, RECEIVE_DEADLINE_S)) -> web.Application:
    """The aiohttp application over ``store`` (and, for ``serve``, a ``Studio``), open to the requests
    ``access`` lets through (``magjax.web.access``); ``receive_timeouts``: (idle, overall) seconds an upload's body
    may take (``_receive``)."""
    app = web.Application(middlewares=[guard(access, page_policy(os.path.join(STATIC, "index.html"))), _errors])
    app[STORE], app[STUDIO], app[SOCKETS], app[ACCESS] = store, studio, set(), access
    app[DROPS] = {"folder": tempfile.mkdtemp(prefix="magjax-avatars-"), "lock": asyncio.Lock(), "count": 0, "busy": 0,
                  "timeouts": receive_timeouts}
    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC, follow_symlinks=False, show_index=False)
    app.router.add_get("/api/info", info)
    app.router.add_get("/api/motions/{id}/joints", joints)
    app.router.add_get("/api/motions/{id}/audio", audio)
    app.router.add_get("/api/motions/{id}/face", face)
    app.router.add_get("/api/face_mesh", face_mesh)
    app.router.add_get("/api/avatar", avatar_file)
    app.router.add_post("/api/avatar", drop_avatar)
    app.router.add_get("/api/motions/{id}/avatar", avatar_motion)
    app.router.add_post("/api/jobs", submit)
    app.router.add_get("/api/jobs/{id}", job_status)
    app.router.add_get("/api/jobs/{id}/{file}", download)
    app.router.add_get("/ws/live", live)

    async def started(app):
        if studio is not None:
            await studio.start()

    async def closing(app):
        for ws in list(app[SOCKETS]):
            await ws.close(code=1001, message=b"server shutdown")

    async def cleanup(app):
        if studio is not None:
            await studio.stop()
        shutil.rmtree(app[DROPS]["folder"], ignore_errors=True)

    app.on_startup.append(started)
    app.on_shutdown.append(closing)
    app.on_cleanup.append(cleanup)
    return app


def run_server(app: web.Application, host: str, port: int, announce=print) -> None:
    """Serve ``app`` on ``host``:``port`` (0: any free port) until SIGINT or SIGTERM, then close the live
    sockets and stop cleanly. ``announce(url)`` is called once the socket listens, with the page's URL and
    its token (``?token=...``)."""

    async def main():
        runner = web.AppRunner(app, handle_signals=False, access_log=None)
        await runner.setup()
        try:
            site = web.TCPSite(runner, host, port)
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise MagjaxError(f"cannot listen on {host}:{port} ({exc.strerror or exc}): give another --port "
                              "(0 picks a free one)") from None
        bound = runner.addresses[0][1]
        name = "127.0.0.1" if host in ("0.0.0.0", "", "::") else f"[{host}]" if ":" in host else host
        announce(f"http://{name}:{bound}/?token={app[ACCESS].token}")
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            await runner.cleanup()

    asyncio.run(main())
