"""``magjax view`` (motions in the browser) and ``magjax serve`` (the page plus generation and live gestures)."""

from __future__ import annotations

import argparse
import sys

from magjax.commands.args import add_sampler_args, positive_int, sampler_config
from magjax.commands.generate import hop_seconds, hubert_context
from magjax.core.errors import MagjaxError
from magjax.core.live import LIVE, LiveConfig
from magjax.web.limits import SERVE

LOCAL = ("127.0.0.1", "localhost", "::1")


def _names(args) -> list[str | None]:
    names = [n.strip() for n in args.names.split(",")] if args.names else []
    if names and len(names) != len(args.motion):
        raise MagjaxError(f"--names gives {len(names)} names for {len(args.motion)} motions: give one per motion")
    return names or [None] * len(args.motion)


def _announce(args, what: str):
    def say(url):
        if args.host not in LOCAL:
            print(f"magjax: serving on {args.host}: whoever has the URL's token and reaches this machine's port can use the "
                  "page (reach it by another name or address with --allow-host NAME)", file=sys.stderr)
        print(f"{what} at {url} (Ctrl-C to stop)", flush=True)
    return say


def _access(args):
    from magjax.web.access import Access

    return Access.new(args.host, args.allow_host)


def _load(args, body):
    from magjax.web.face_mesh import head_mesh
    from magjax.web.motions import MotionStore, load_view_motion

    avatar = None
    if args.avatar:
        from magjax.output.avatar import load_avatar, read_bone_map

        avatar = load_avatar(args.avatar, read_bone_map(args.bone_map) if args.bone_map else None)
    store = MotionStore(head_mesh(args.smplx_model) if args.smplx_model else None, avatar, body)
    for path, name in zip(args.motion, _names(args), strict=True):
        store.add(load_view_motion(path, body, audio=args.audio, name=name, head=store.head))
    return store


def cmd_view(args, overrides) -> int:
    """``magjax view``: serve the 3D page for motion files until interrupted."""
    from magjax.body import resolve_body_model
    from magjax.web import server

    store = _load(args, resolve_body_model(args.smplx_model))
    app = server.build_app(store, access=_access(args))
    server.run_server(app, args.host, args.port, _announce(args, f"{len(args.motion)} motion(s)"))
    print("magjax: stopped", file=sys.stderr)
    return 0


def cmd_serve(args, overrides) -> int:
    """``magjax serve``: the page with generation from uploads and live audio for a checkpoint, until interrupted."""
    from magjax.body import resolve_body_model
    from magjax.web import server
    from magjax.web.studio import Studio, StudioConfig

    live = LiveConfig(args.right_context, None if args.hop == "window" else args.hop, args.hubert_context)
    if args.live_backlog <= 0:
        raise MagjaxError(f"--live-backlog {args.live_backlog:g}: give the seconds of live audio that may wait, more than 0")
    cfg = StudioConfig(queue=args.queue, max_live=args.max_live, max_upload_mb=args.max_upload_mb, live_backlog=args.live_backlog,
                       keep_results=args.keep_results, keep_mb=args.keep_mb, live=live, sampler=sampler_config(args))
    store = _load(args, resolve_body_model(args.smplx_model))
    print(f"loading {args.checkpoint} and compiling the live stream ...", flush=True)
    studio = Studio.open(args.checkpoint, store, cfg, hubert_model=args.hubert_model, smplx_model=args.smplx_model)
    app = server.build_app(store, studio, access=_access(args))
    server.run_server(app, args.host, args.port, _announce(args, "magjax serve"))
    print("magjax: stopped", file=sys.stderr)
    return 0


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text!r}")
    return value


def _common(p) -> None:
    p.add_argument("--audio", help="a wav played with the motions (the speech they were made for)")
    p.add_argument("--names", metavar="A,B,...", help="labels of the motions on the page (default: the file names)")
    p.add_argument("--smplx-model", help="SMPL-X model .npz for the joints, and the face drawn on its head mesh with the "
                   "motion's jaw and expressions (default: the built-in skeleton, the jaw drawn as a chin)")
    p.add_argument("--avatar", help="a humanoid .vrm (0.x or 1.0), .glb or .gltf (Mixamo bone names; a .gltf's files are read from its own "
                                    "folder only) that each motion moves on the page "
                   "(retargeted as magjax export --avatar does) instead of the skeleton")
    p.add_argument("--bone-map", metavar="JSON", help="with --avatar, a glTF humanoid named otherwise: a JSON object {human bone: "
                   "node name}")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only; "
                   "0.0.0.0 exposes the page to the network)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 picks a free one, printed)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="another name or address the page may be opened by (repeatable; default: localhost, 127.0.0.1, "
                   "::1 and --host). Every launch prints its URL with a fresh token; the page and the API need it")


def register(sub) -> None:
    """Add the ``view and serve`` subcommands and their flags to the CLI's subparsers ``sub``."""
    p = sub.add_parser("view", help="a 3D viewer in the browser for BEAT2-format motions, side by side, with sound",
                       description="Start a local web server and print its URL: the page draws each motion's SMPL-X skeleton "
                       "in 3D (drag to orbit, wheel to zoom), with play/pause, a frame slider, speed, the audio in sync and "
                       "per-frame wrist speeds. Any BEAT2-format npz loads (poses, trans, betas, expressions). Nothing is "
                       "fetched from the network: three.js comes with magjax.")
    p.add_argument("motion", nargs="+", help="BEAT2 npz files (e.g. a generated motion and its ground truth)")
    _common(p)
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("serve", help="the viewer page plus generation: upload speech, or speak into the microphone",
                       description="Load a stage-2 run once and serve the viewer page with two more panels: upload a wav "
                       "(with a transcript or a TextGrid) and watch its progress, play the result, download npz / BVH / mp4; "
                       "and live: the browser's microphone (16-bit PCM at its rate, over a WebSocket) drives a GestureStream, whose frames "
                       "are drawn as they come, with the latency shown. Motions given on the command line are shown too.")
    p.add_argument("motion", nargs="*", help="BEAT2 npz files to show at the start (optional)")
    p.add_argument("--checkpoint", required=True, help="stage-2 workdir (magjax train mmag)")
    p.add_argument("--hubert-model", help="HuBERT directory when it moved since magjax prepare")
    _common(p)
    p.add_argument("--queue", type=positive_int, default=SERVE.queue,
                   help=f"uploads waiting at most (default {SERVE.queue}); more are refused")
    p.add_argument("--max-live", type=positive_int, default=SERVE.max_live,
                   help=f"live streams at once (default {SERVE.max_live}: one fits two cores)")
    p.add_argument("--live-backlog", type=_seconds, default=SERVE.live_backlog, metavar="S",
                   help=f"seconds of a live stream's audio waiting for generation at most (default {SERVE.live_backlog:g}); a "
                   "client past it is told and disconnected")
    p.add_argument("--max-upload-mb", type=float, default=SERVE.max_upload_mb,
                   help=f"largest upload in MB (default {SERVE.max_upload_mb:g})")
    p.add_argument("--keep-results", type=positive_int, default=SERVE.keep_results,
                   help=f"finished uploads kept with their files (default {SERVE.keep_results}); past it the oldest finished are removed")
    p.add_argument("--keep-mb", type=float, default=SERVE.keep_mb,
                   help=f"disk the kept uploads may take in MB (default {SERVE.keep_mb:g}); past it the oldest finished are removed")
    p.add_argument("--hop", type=hop_seconds, default=LIVE.hop, metavar="S",
                   help=f"live windows' hop in seconds (default {LIVE.hop}; 'window': the run's window hop), as magjax stream")
    p.add_argument("--right-context", type=_seconds, default=LIVE.right_context, metavar="S",
                   help=f"seconds of audio a live chunk's features wait for (default {LIVE.right_context})")
    p.add_argument("--hubert-context", type=hubert_context, default=LIVE.hubert_context, metavar="S",
                   help=f"seconds of HuBERT frames before a live chunk its transformer sees (default {LIVE.hubert_context:g}; "
                   "'chunk': each chunk's own forward), as magjax stream")
    add_sampler_args(p)
    p.set_defaults(func=cmd_serve)
