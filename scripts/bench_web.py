"""Live gestures in the browser: latency from the microphone to the frame drawn in the page, next to
``magjax stream``'s on the same speech, one after the other on the same machine.

    python scripts/bench_web.py --run demo_out/runs/mmag --audio demo_out/data/wave16k/CLIP.wav
    python scripts/bench_web.py --run RUN --audio speech.wav --seconds 60 --hop 0.2 --right-context 0
    python scripts/bench_web.py --run RUN --audio speech.wav --load 4     # live clients at once; uploads beside one
    python scripts/bench_web.py --run RUN --audio speech.wav --hour 60    # the server's memory over an hour of live audio

Page: ``magjax serve --checkpoint RUN`` (a subprocess) and headless Chromium (``tests/browser.py``)
whose fake microphone plays the wav in real time; the page's live panel streams it as 16-bit PCM over the
WebSocket and draws the frames that come back at 30 fps. A frame's latency runs from when the last sample of its
audio reached the page's audio worklet (the audio clock's stamp, mapped onto the page's clock: the rest of the
20-ms block, the hand-over to the page and the WebSocket are in it) to drawing the frame; frames the page
jumped over (a second behind) are counted, not drawn; the server's own part (push to frames out) is reported
beside it. CLI: ``magjax stream
--realtime`` on the same seconds of the wav at the same hop and right context. Needs Chromium and
chromedriver (``apt-get install chromium chromium-driver``).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time

import numpy as np
import soundfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))  # browser.py
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # scripts/: bench

from bench import live_config, write_json

from magjax.core.live import LIVE


def page_latency(run: str, audio: str, seconds: float, hop: float, right_context: float, avatar: str | None = None) -> dict:
    from browser import ServerProcess, chromium, wait_for

    server = ServerProcess("serve", "--checkpoint", run, "--hop", str(hop), "--right-context", str(right_context),
                           *(["--avatar", avatar] if avatar else []))
    driver = chromium(fake_audio=audio)
    try:
        driver.get(server.url)
        wait_for(driver, "window.magjax && window.magjax.ready")
        driver.find_element("id", "live-start").click()
        wait_for(driver, "window.magjax.live && window.magjax.live.latencies.length > 0", timeout=60)
        driver.execute_script("const l = window.magjax.live; l.latencies.length = 0; l.serverLatencies.length = 0; l.ticks = 0;"
                              "l.skipped = 0; window.magjax.benchFrom = l.next;")
        t0 = time.perf_counter()
        time.sleep(seconds)
        page, srv, received, ticks, skipped, drawn = driver.execute_script(
            "const l = window.magjax.live; return [l.latencies, l.serverLatencies, l.received, l.ticks, l.skipped,"
            " l.next - window.magjax.benchFrom];")
        refresh = ticks / (time.perf_counter() - t0)
        driver.find_element("id", "live-stop").click()
    finally:
        driver.quit()
        server.stop()
    page = np.asarray(page) / 1000.0
    return {"path": "page (mic -> drawn)" + (f", avatar {os.path.basename(avatar)}" if avatar else ""), "frames": len(page),
            "p50": float(np.percentile(page, 50)),
            "p95": float(np.percentile(page, 95)), "max": float(page.max()),
            "server_p50": float(np.percentile(srv, 50)), "server_p95": float(np.percentile(srv, 95)), "received": received,
            "refresh_hz": refresh, "skipped": int(skipped), "drawn": int(drawn) - int(skipped)}


def stream_latency(run: str, audio: str, seconds: float, hop: float, right_context: float) -> dict:
    from magjax.generation.stream import stream_to_file

    x, rate = soundfile.read(audio, dtype="float32")
    with tempfile.TemporaryDirectory() as tmp:
        cut = os.path.join(tmp, "cut.wav")
        soundfile.write(cut, x[: int(seconds * rate)], rate)
        rep = stream_to_file(run, cut, os.path.join(tmp, "out.npz"), realtime=True, live=live_config(right_context, hop))
    return {"path": "magjax stream --realtime", "frames": rep.frames, "p50": rep.latency_p50, "p95": rep.latency_p95,
            "max": rep.latency_max, "kept_up": rep.kept_up}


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
    from browser import ServerProcess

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
    from browser import ServerProcess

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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="stage-2 workdir")
    p.add_argument("--audio", required=True, help="16-bit PCM wav the fake microphone plays (looped)")
    p.add_argument("--seconds", type=float, default=30.0, help="seconds measured after the first frame (default 30)")
    p.add_argument("--hop", type=float, default=LIVE.hop, help=f"live hop in seconds (default {LIVE.hop:g}, magjax serve's)")
    p.add_argument("--right-context", type=float, default=LIVE.right_context,
                   help=f"seconds (default {LIVE.right_context:g}, magjax serve's)")
    p.add_argument("--load", type=int, metavar="N", default=0,
                   help="instead of the page: up to N paced live clients at once (without a browser), then one beside "
                   "uploads; the largest number that keeps up and uploads per minute")
    p.add_argument("--upload-seconds", type=float, default=10.0, help="--load: seconds of speech per upload (default 10)")
    p.add_argument("--hour", type=float, metavar="MINUTES", default=0,
                   help="instead of the page: one live session of MINUTES of speech sent faster than real time; the "
                   "server's resident memory every --every minutes of audio")
    p.add_argument("--every", type=float, default=5.0, help="--hour: minutes of audio between memory readings (default 5)")
    p.add_argument("--avatar", help="the page's rows again with this avatar (.vrm / .glb; 'test': magjax.testing.avatars' "
                   "VRM 1.0) moved live instead of the skeleton")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    if args.hour:
        rows = long_session(args.run, args.audio, args.hour, args.hop, args.right_context, args.every)
        print("| minutes of audio | server resident memory | frames | wall |\n|---|---|---|---|")
        for r in rows:
            print(f"| {r['audio_min']:g} | {r['rss_mb']:.0f} MB | {r['frames']} | {r['wall_s']:.0f} s |")
        write_json(args.json, rows)
        return 0
    if args.load:
        rows = live_load(args.run, args.audio, args.seconds, args.hop, args.right_context, args.load, args.upload_seconds)
        print("| load | streams | kept up | server latency p50 / p95 (last quarter p95) | uploads per minute |\n|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['what']} | {r['streams']} | {'yes' if r['kept_up'] else 'no'} | {r['p50']:.3f} / {r['p95']:.3f} s "
                  f"({r['last_quarter_p95']:.3f}) | {r.get('uploads_per_minute', '-')} |")
        write_json(args.json, rows)
        return 0
    from browser import missing_browser

    if (why := missing_browser()) is not None:
        print(f"bench_web: {why}", file=sys.stderr)
        return 2
    rows = [page_latency(args.run, args.audio, args.seconds, args.hop, args.right_context),
            stream_latency(args.run, args.audio, args.seconds, args.hop, args.right_context)]
    if args.avatar:
        with tempfile.TemporaryDirectory() as tmp:
            avatar = args.avatar
            if avatar == "test":
                from magjax.testing.avatars import write_avatar

                avatar = str(write_avatar(os.path.join(tmp, "test_avatar.vrm"), "vrm1"))
            rows.insert(1, page_latency(args.run, args.audio, args.seconds, args.hop, args.right_context, avatar))
    print(f"hop {args.hop:g} s, right context {args.right_context:g} s, {args.seconds:g} s of speech\n")
    print("| path | frames | latency p50 | p95 | max | server part p50 / p95 |\n|---|---|---|---|---|---|")
    for r in rows:
        server = f"{r['server_p50']:.3f} / {r['server_p95']:.3f} s (page redrawn {r['refresh_hz']:.0f} times a second; " \
            f"{r['skipped']} frames skipped)" \
            if "server_p50" in r else \
            f"kept up: {'yes' if r['kept_up'] else 'no'}"
        print(f"| {r['path']} | {r['frames']} | {r['p50']:.3f} s | {r['p95']:.3f} s | {r['max']:.3f} s | {server} |")
    write_json(args.json, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
