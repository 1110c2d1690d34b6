"""``magjax serve`` under load, without a page: several live clients at once beside uploads (``live_load``), and
the server's memory over one long live session (``long_session``). ``python -m scripts.bench web --load N`` and
``--hour MINUTES`` print their tables."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import soundfile


async def _paced_client(session, pcm: bytes, seconds: float) -> dict:
    """One live client sending ``pcm`` (16-bit, 16 kHz) in 20-ms blocks at speaking speed for ``seconds``: the
    server's latency of each frame, and how far behind the last frame came after the audio ended."""
    import asyncio

    lat, frames = [], 0
    async with session.ws_connect("/ws/live") as ws:
        await ws.send_json({"type": "start", "rate": 16000})
        ready = await ws.receive_json(timeout=120)
        if ready.get("type") != "ready":
            raise RuntimeError(f"live start refused: {ready}")

        async def reader():
            nonlocal frames
            async for msg in ws:
                data = json.loads(msg.data)
                if data["type"] == "frames":
                    lat.extend(data["server_latency"])
                    frames += data["n"]
                elif data["type"] in ("end", "error"):
                    return data

        task = asyncio.create_task(reader())
        t0 = time.perf_counter()
        n = int(seconds * 16000) * 2
        for k, i in enumerate(range(0, n, 640)):
            await ws.send_bytes(pcm[i % len(pcm): i % len(pcm) + 640])
            delay = t0 + (k + 1) * 0.02 - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
        spoken = time.perf_counter()
        await ws.send_json({"type": "stop"})
        end = await asyncio.wait_for(task, 600)
        tail = time.perf_counter() - spoken
    lat = np.asarray(lat)
    quarter = max(1, len(lat) // 4)
    return {"frames": frames, "end": end.get("type") if end else None, "p50": float(np.percentile(lat, 50)),
            "p95": float(np.percentile(lat, 95)), "first_quarter_p95": float(np.percentile(lat[:quarter], 95)),
            "last_quarter_p95": float(np.percentile(lat[-quarter:], 95)), "tail_s": tail}


def live_load(run: str, audio: str, seconds: float, hop: float, right_context: float, most: int, upload_seconds: float) -> list[dict]:
    """``magjax serve`` without a page: 1 .. ``most`` live clients at once, each paced at speaking speed (a
    stream keeps up when its last quarter's latency p95 is within 0.5 s of its first quarter's: no growing
    backlog); then one live client beside uploads of ``upload_seconds`` of the same speech sent one after
    another, counting the uploads done per minute."""
    import asyncio

    import aiohttp

    from magjax.testing.browser import ServerProcess
    from magjax.web.access import HEADER

    x, rate = soundfile.read(audio, dtype="float32")
    pcm = (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()
    wav = io.BytesIO()
    soundfile.write(wav, x[: int(upload_seconds * rate)], rate, subtype="PCM_16", format="WAV")
    upload = wav.getvalue()
    server = ServerProcess("serve", "--checkpoint", run, "--hop", str(hop), "--right-context", str(right_context),
                           "--max-live", str(most), "--queue", "2")
    rows = []
    try:
        async def streams(n):
            async with aiohttp.ClientSession(server.origin, headers={HEADER: server.token}) as session:
                return await asyncio.gather(*(_paced_client(session, pcm, seconds) for _ in range(n)))

        for n in range(1, most + 1):
            got = asyncio.run(streams(n))
            kept = all(g["last_quarter_p95"] <= g["first_quarter_p95"] + 0.5 and g["end"] == "end" for g in got)
            rows.append({"what": f"{n} live stream(s) at once", "streams": n, "kept_up": kept,
                         "p50": max(g["p50"] for g in got), "p95": max(g["p95"] for g in got),
                         "last_quarter_p95": max(g["last_quarter_p95"] for g in got), "tail_s": max(g["tail_s"] for g in got)})
            print(json.dumps(rows[-1]), flush=True)
            if not kept:
                break

        async def beside():
            async with aiohttp.ClientSession(server.origin, headers={HEADER: server.token}) as session:
                done, t0 = 0, time.perf_counter()

                async def uploads():
                    nonlocal done
                    while time.perf_counter() - t0 < seconds:
                        form = aiohttp.FormData()
                        form.add_field("audio", upload, filename="load.wav", content_type="audio/wav")
                        async with session.post("/api/jobs", data=form) as res:
                            job = await res.json()
                        if res.status != 200:
                            await asyncio.sleep(0.5)
                            continue
                        while True:
                            async with session.get(f"/api/jobs/{job['id']}") as res:
                                state = (await res.json())["state"]
                            if state in ("done", "failed"):
                                done += state == "done"
                                break
                            await asyncio.sleep(0.2)

                live, _ = await asyncio.gather(_paced_client(session, pcm, seconds), uploads())
                return live, done, time.perf_counter() - t0

        live, done, wall = asyncio.run(beside())
        rows.append({"what": f"1 live stream beside uploads of {upload_seconds:g} s", "streams": 1,
                     "kept_up": live["last_quarter_p95"] <= live["first_quarter_p95"] + 0.5, "p50": live["p50"], "p95": live["p95"],
                     "last_quarter_p95": live["last_quarter_p95"], "tail_s": live["tail_s"],
                     "uploads_done": done, "uploads_per_minute": round(60 * done / wall, 1)})
        print(json.dumps(rows[-1]), flush=True)
    finally:
        server.stop()
    return rows


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmRSS:")) / 1024


def long_session(run: str, audio: str, minutes: float, hop: float, right_context: float, every: float = 5.0) -> list[dict]:
    """``magjax serve``'s memory over one live session of ``minutes`` of speech (the clip looped), sent faster
    than real time: 1-s blocks, each sent once the frames of all but the last 4 s have come back (so the
    stream runs as fast as the server can and the audio waiting stays under ``--live-backlog``). The server
    process's resident memory every ``every`` minutes of audio, with the frames received and the wall time."""
    import asyncio

    import aiohttp

    from magjax.testing.browser import ServerProcess
    from magjax.web.access import HEADER

    x, rate = soundfile.read(audio, dtype="float32")
    if rate != 16000:
        import soxr

        x = soxr.resample(x, rate, 16000)
    pcm = (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()
    server = ServerProcess("serve", "--checkpoint", run, "--hop", str(hop), "--right-context", str(right_context))
    rows = []

    async def go():
        async with aiohttp.ClientSession(server.origin, headers={HEADER: server.token}) as session, \
                session.ws_connect("/ws/live", max_msg_size=2**24) as ws:
                await ws.send_json({"type": "start", "rate": 16000})
                ready = await ws.receive_json(timeout=300)
                if ready.get("type") != "ready":
                    raise RuntimeError(f"live start refused: {ready}")
                frames, got = 0, asyncio.Event()

                async def reader():
                    nonlocal frames
                    async for msg in ws:
                        data = json.loads(msg.data)
                        if data["type"] == "frames":
                            frames += data["n"]
                            got.set()
                        elif data["type"] in ("end", "error"):
                            return data

                task = asyncio.create_task(reader())
                t0, second = time.perf_counter(), 32000
                for k in range(int(minutes * 60)):
                    while frames < (k - 4) * 30 and not task.done():
                        got.clear()
                        await asyncio.wait_for(got.wait(), 300)
                    if task.done():
                        raise RuntimeError(f"the stream ended early: {task.result()}")
                    i = (k * second) % len(pcm)
                    block = (pcm[i:] + pcm)[:second]
                    await ws.send_bytes(block)
                    if (k + 1) % int(every * 60) == 0:
                        rows.append({"audio_min": (k + 1) / 60, "rss_mb": round(_rss_mb(server.proc.pid), 1),
                                     "frames": frames, "wall_s": round(time.perf_counter() - t0, 1)})
                        print(json.dumps(rows[-1]), flush=True)
                await ws.send_json({"type": "stop"})
                end = await asyncio.wait_for(task, 600)
                if not end or end["type"] != "end":
                    raise RuntimeError(f"the stream did not end cleanly: {end}")

    try:
        asyncio.run(go())
    finally:
        server.stop()
    return rows
