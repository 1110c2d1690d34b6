"""Live gestures in the browser: latency from the microphone to the frame drawn in the page, next to
``magjax stream``'s on the same speech, one after the other on the same machine.

    python scripts/bench_web.py --run demo_out/runs/mmag --audio demo_out/data/wave16k/CLIP.wav
    python scripts/bench_web.py --run RUN --audio speech.wav --seconds 60 --hop 0.2 --right-context 0

Page: ``magjax serve --checkpoint RUN`` (a subprocess) and headless Chromium (``magjax.testing.browser``)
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
import json
import os
import sys
import tempfile
import time

import numpy as np
import soundfile


def page_latency(run: str, audio: str, seconds: float, hop: float, right_context: float) -> dict:
    from magjax.testing.browser import ServerProcess, chromium, wait_for

    server = ServerProcess("serve", "--checkpoint", run, "--hop", str(hop), "--right-context", str(right_context))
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
    return {"path": "page (mic -> drawn)", "frames": len(page), "p50": float(np.percentile(page, 50)),
            "p95": float(np.percentile(page, 95)), "max": float(page.max()),
            "server_p50": float(np.percentile(srv, 50)), "server_p95": float(np.percentile(srv, 95)), "received": received,
            "refresh_hz": refresh, "skipped": int(skipped), "drawn": int(drawn) - int(skipped)}


def stream_latency(run: str, audio: str, seconds: float, hop: float, right_context: float) -> dict:
    from magjax.generation.stream import stream_to_file

    x, rate = soundfile.read(audio, dtype="float32")
    with tempfile.TemporaryDirectory() as tmp:
        cut = os.path.join(tmp, "cut.wav")
        soundfile.write(cut, x[: int(seconds * rate)], rate)
        rep = stream_to_file(run, cut, os.path.join(tmp, "out.npz"), realtime=True, hop=hop, right_context=right_context)
    return {"path": "magjax stream --realtime", "frames": rep.frames, "p50": rep.latency_p50, "p95": rep.latency_p95,
            "max": rep.latency_max, "kept_up": rep.kept_up}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="stage-2 workdir")
    p.add_argument("--audio", required=True, help="16-bit PCM wav the fake microphone plays (looped)")
    p.add_argument("--seconds", type=float, default=30.0, help="seconds measured after the first frame (default 30)")
    p.add_argument("--hop", type=float, default=0.5, help="live hop in seconds (default 0.5, magjax serve's)")
    p.add_argument("--right-context", type=float, default=0.25, help="seconds (default 0.25, magjax serve's)")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    from magjax.testing.browser import missing_browser

    if (why := missing_browser()) is not None:
        print(f"bench_web: {why}", file=sys.stderr)
        return 2
    rows = [page_latency(args.run, args.audio, args.seconds, args.hop, args.right_context),
            stream_latency(args.run, args.audio, args.seconds, args.hop, args.right_context)]
    print(f"hop {args.hop:g} s, right context {args.right_context:g} s, {args.seconds:g} s of speech\n")
    print("| path | frames | latency p50 | p95 | max | server part p50 / p95 |\n|---|---|---|---|---|---|")
    for r in rows:
        server = f"{r['server_p50']:.3f} / {r['server_p95']:.3f} s (page redrawn {r['refresh_hz']:.0f} times a second; " \
            f"{r['skipped']} frames skipped)" \
            if "server_p50" in r else \
            f"kept up: {'yes' if r['kept_up'] else 'no'}"
        print(f"| {r['path']} | {r['frames']} | {r['p50']:.3f} s | {r['p95']:.3f} s | {r['max']:.3f} s | {server} |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
