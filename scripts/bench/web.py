"""Live gestures in the browser: latency from the microphone to the frame drawn in the page, next to
``magjax stream``'s on the same speech, one after the other on the same machine.

    python -m scripts.bench web --run demo_out/runs/mmag --audio demo_out/data/wave16k/CLIP.wav
    python -m scripts.bench web --run RUN --audio speech.wav --seconds 60 --hop 0.2 --right-context 0
    python -m scripts.bench web --run RUN --audio speech.wav --load 4     # live clients at once; uploads beside one
    python -m scripts.bench web --run RUN --audio speech.wav --hour 60    # the server's memory over an hour of live audio

Page: ``magjax serve --checkpoint RUN`` (a subprocess) and headless Chromium (``magjax/testing/browser.py``)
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

import os
import sys
import tempfile
import time

import numpy as np
import soundfile

from magjax.core.live import LIVE
from scripts.bench.fixtures import live_config
from scripts.bench.timing import topic_parser, write_json
from scripts.bench.web_load import live_load, long_session


def page_latency(run: str, audio: str, seconds: float, hop: float, right_context: float, avatar: str | None = None) -> dict:
    from magjax.testing.browser import ServerProcess, chromium, wait_for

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


def main(argv=None) -> int:
    p = topic_parser("web", __doc__)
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
    from magjax.testing.browser import missing_browser

    if (why := missing_browser()) is not None:
        print(f"bench web: {why}", file=sys.stderr)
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
