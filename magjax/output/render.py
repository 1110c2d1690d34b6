"""``magjax render``: a video of a BEAT2-format motion (its skeleton, or the SMPL-X mesh), front and side views, audio
muxed in.

Joint positions come from forward kinematics (the built-in skeleton, or an SMPL-X model file), and the jaw is
drawn from its joint to the chin its rotation carries (red), so the mouth is seen opening. With an
SMPL-X model file the body is drawn as a shaded mesh instead (vertices from the ``smplx`` package, the
``torch`` extra; faces painted back to front, Lambert shading by the face normal). Frames are drawn
with Pillow (lines per bone, thicker for the body, thin for the fingers) and encoded by the
ffmpeg binary of the ``imageio-ffmpeg`` wheel (H.264 + AAC), so nothing needs a system install. Without
ffmpeg (or with ``.gif`` as the output suffix) an animated GIF is written instead (no sound).

Dimension legend: T frames, 55 joints.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import tempfile

import imageio_ffmpeg
import numpy as np
import soundfile
from PIL import Image, ImageDraw

from magjax.body import resolve_body_model
from magjax.body.frames import drawn_joints
from magjax.body.skeleton import PARENTS
from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError
from magjax.readers.audio import load_audio
from magjax.readers.beat2 import load_motion

_BODY = set(range(22))
COLOURS = {"generated": (40, 110, 200), "ground truth": (60, 160, 80)}


def _project(joints: np.ndarray, view: str) -> np.ndarray:
    """[T, 55, 3] (SMPL-X: y up, z forward) -> [T, 55, 2] screen coordinates (x right, y up)."""
    return joints[..., [0, 1]] * [-1, 1] if view == "front" else joints[..., [2, 1]]


def _frame_box(points: list[np.ndarray], margin: float = 0.15):
    allp = np.concatenate([p.reshape(-1, 2) for p in points])
    lo, hi = allp.min(0), allp.max(0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.3) * (1 + margin)
    return centre, half


def draw_frames(tracks: dict[str, np.ndarray], size: int = 360, start: int = 0):
    """Yield RGB frames [H, W, 3] uint8: for each track (name -> joints [T, 55, 3], or [T, 56, 3] with the chin
    last: ``drawn_joints``, drawn from the jaw so that it opens) a front and a side panel of ``size`` x
    ``size`` pixels, tracks side by side; a fixed camera per panel over the clip."""

    names = list(tracks)
    n = min(len(v) for v in tracks.values())
    views = ("front", "side")
    proj = {(k, v): _project(np.asarray(tracks[k][:n]), v) for k in names for v in views}
    boxes = {v: _frame_box([proj[(k, v)] for k in names]) for v in views}
    width = size * len(views) * len(names)
    for t in range(n):
        img = Image.new("RGB", (width, size), (250, 250, 250))
        d = ImageDraw.Draw(img)
        for i, k in enumerate(names):
            colour = COLOURS.get(k, (200, 80, 40))
            for jv, v in enumerate(views):
                x0 = (i * len(views) + jv) * size
                centre, half = boxes[v]
                p = (proj[(k, v)][t] - centre) / half  # [-1, 1]
                px = np.stack([x0 + (p[:, 0] + 1) / 2 * size, (1 - (p[:, 1] + 1) / 2) * size], -1)
                floor = (1 - ((proj[(k, v)][:, :, 1].min() - centre[1]) / half + 1) / 2) * size
                d.line([(x0, floor), (x0 + size, floor)], fill=(200, 200, 200), width=1)
                for j, parent in enumerate(PARENTS[1:], start=1):
                    w = 4 if j in _BODY else 1
                    d.line([tuple(px[parent]), tuple(px[j])], fill=colour, width=w)
                d.ellipse([tuple(px[15] - 6), tuple(px[15] + 6)], outline=colour, width=2)  # head
                if len(px) > 55:  # the jaw, from its joint to the chin
                    d.line([tuple(px[22]), tuple(px[55])], fill=(200, 60, 60), width=3)
                d.text((x0 + 6, 4), f"{k} - {v}", fill=(90, 90, 90))
            d.text((6, size - 14), f"{(start + t) / FPS:6.2f} s", fill=(90, 90, 90))
        yield np.asarray(img)


def mesh_vertices(smplx_model: str, motion, n: int, body) -> tuple[np.ndarray, np.ndarray]:
    """SMPL-X vertices [n, V, 3] of ``motion`` (its betas, expressions and translation) and faces [F, 3]."""
    try:
        import smplx
        import torch
    except ImportError:
        raise DataError("mesh rendering needs the torch extra (pip install 'magjax[torch]'); without --smplx-model a skeleton is "
                        "drawn") from None
    model = smplx.create(smplx_model, model_type="smplx", use_pca=False, num_betas=body.num_betas,
                         num_expression_coeffs=body.num_expressions, batch_size=n)
    p = torch.from_numpy(np.ascontiguousarray(motion.poses[:n], np.float32))
    betas = np.zeros((n, body.num_betas), np.float32)
    k = min(body.num_betas, motion.betas.shape[-1])
    betas[:, :k] = motion.betas[..., :k]
    expr = np.zeros((n, body.num_expressions), np.float32)
    k = min(body.num_expressions, motion.expressions.shape[-1])
    expr[:, :k] = motion.expressions[:n, :k]
    with torch.no_grad():
        out = model(betas=torch.from_numpy(betas), expression=torch.from_numpy(expr),
                    transl=torch.from_numpy(np.ascontiguousarray(motion.trans[:n], np.float32)),
                    global_orient=p[:, 0:3], body_pose=p[:, 3:66], jaw_pose=p[:, 66:69], leye_pose=p[:, 69:72],
                    reye_pose=p[:, 72:75], left_hand_pose=p[:, 75:120], right_hand_pose=p[:, 120:165])
    return out.vertices.numpy(), np.asarray(model.faces, np.int64)


def draw_mesh_frames(tracks: dict[str, tuple[np.ndarray, np.ndarray]], size: int = 360, start: int = 0):
    """Like ``draw_frames`` for meshes: tracks name -> (vertices [T, V, 3], faces [F, 3])."""

    names = list(tracks)
    n = min(len(v[0]) for v in tracks.values())
    views = ("front", "side")
    boxes = {v: _frame_box([_project(tracks[k][0][:n:max(1, n // 30)], v) for k in names]) for v in views}
    light = np.asarray([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    for t in range(n):
        img = Image.new("RGB", (size * len(views) * len(names), size), (250, 250, 250))
        d = ImageDraw.Draw(img)
        for i, k in enumerate(names):
            verts, faces = tracks[k]
            base = np.asarray(COLOURS.get(k, (200, 80, 40)), np.float64)
            for jv, v in enumerate(views):
                x0 = (i * len(views) + jv) * size
                centre, half = boxes[v]
                cam = verts[t] if v == "front" else verts[t][:, [2, 1, 0]] * [1, 1, -1]  # side: look along -x
                tri = cam[faces]
                normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
                normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
                shade = np.clip(np.abs(normal @ light), 0.15, 1.0)
                order = np.argsort(tri[:, :, 2].mean(1))  # far (small z) first
                p2 = (_project(verts[t], v) - centre) / half
                px = np.stack([x0 + (p2[:, 0] + 1) / 2 * size, (1 - (p2[:, 1] + 1) / 2) * size], -1)
                for f in order:
                    c = tuple(int(x) for x in base * (0.35 + 0.65 * shade[f]))
                    d.polygon([tuple(px[a]) for a in faces[f]], fill=c)
                d.text((x0 + 6, 4), f"{k} - {v}", fill=(90, 90, 90))
            d.text((6, size - 14), f"{(start + t) / FPS:6.2f} s", fill=(90, 90, 90))
        yield np.asarray(img)


def render(motion_path: str, out: str, *, audio: str | None = None, compare: str | None = None, smplx_model: str | None = None,
           size: int = 360, max_seconds: float | None = None) -> dict:
    """Write ``out`` (.mp4 with sound when ffmpeg is there, else/or .gif); returns what was written. ``size``:
    pixels per panel (made even: H.264's 4:2:0 frames need even sides)."""
    if size < 16:
        raise DataError(f"--size {size}: give at least 16 pixels per panel")
    size -= size % 2
    body = resolve_body_model(smplx_model)
    motion = load_motion(motion_path)
    tracks = {"generated": motion}
    if compare:
        tracks["ground truth"] = load_motion(compare)
    n = min(m.num_frames for m in tracks.values())
    if max_seconds:
        n = min(n, int(max_seconds * FPS))
    if n < 1:
        raise DataError(f"{motion_path}: no frames to render")
    os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
    frames = _frames(tracks, n, body, smplx_model, size)
    if out.lower().endswith(".gif") or not _have_ffmpeg():
        gif = out if out.lower().endswith(".gif") else os.path.splitext(out)[0] + ".gif"
        _write_gif(frames, gif)
        return {"path": gif, "frames": n, "seconds": n / FPS, "audio": False}
    wav = None
    if audio:
        wav = _audio_for(audio, n / FPS)
    try:
        _write_mp4(frames, out, (size * 2 * len(tracks), size), wav)
    finally:
        if wav and wav != audio:
            os.unlink(wav)
    return {"path": out, "frames": n, "seconds": n / FPS, "audio": bool(audio)}


def _frames(tracks: dict, n: int, body, smplx_model: str | None, size: int, start: int = 0):
    """Frames of the first ``n`` frames of each motion: a mesh with an SMPL-X model file, else the skeleton."""

    if smplx_model:
        return draw_mesh_frames({k: mesh_vertices(smplx_model, m, n, body) for k, m in tracks.items()}, size, start)
    return draw_frames({k: drawn_joints(body, m.poses[:n], m.betas, m.trans[:n]) for k, m in tracks.items()}, size, start)


def _have_ffmpeg() -> bool:
    try:
        return os.path.exists(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception:
        return False


def _audio_for(path: str, seconds: float) -> str:
    """The audio cut to the video's length, as a temporary 16 kHz wav (ffmpeg reads it)."""

    a = load_audio(path)[: int(round(seconds * SAMPLE_RATE))]
    fd, tmp = tempfile.mkstemp(suffix=".wav")
    os.close(fd)
    soundfile.write(tmp, a, SAMPLE_RATE)
    return tmp


MP4_CRF = 15  # x264 constant rate factor (lower is better; 15 keeps the thin finger lines clean)


def _write_mp4(frames, out: str, size: tuple[int, int], wav: str | None) -> None:
    """Pipe RGB frames [H, W, 3] (W, H even) into the ffmpeg of the imageio-ffmpeg wheel: H.264 + the wav
    as AAC. The child is started with ``start_new_session`` (no Ctrl-C propagation) rather than a Python
    ``preexec_fn``, so no ``fork`` runs Python code in a process whose JAX threads are running."""
    tmp = out + ".part.mp4"
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-vcodec", "rawvideo",
           "-s", f"{size[0]}x{size[1]}", "-pix_fmt", "rgb24", "-r", str(FPS), "-i", "-"]
    cmd += ["-i", wav, "-map", "0:v:0", "-map", "1:a:0", "-acodec", "aac", "-shortest"] if wav else ["-an"]
    cmd += ["-vcodec", "libx264", "-pix_fmt", "yuv420p", "-crf", str(MP4_CRF), "-f", "mp4", tmp]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        for f in frames:
            proc.stdin.write(np.ascontiguousarray(f, np.uint8).tobytes())
        proc.stdin.close()
    except BrokenPipeError:
        pass
    err = proc.stderr.read().decode(errors="replace").strip()
    if proc.wait() != 0:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise RuntimeError(f"ffmpeg failed writing {out}: {err.splitlines()[-1] if err else proc.returncode}")
    os.replace(tmp, out)


def _write_gif(frames, out: str) -> None:

    imgs = [Image.fromarray(f) for i, f in enumerate(frames) if i % 2 == 0]  # 15 fps keeps GIFs small
    tmp = out + ".part.gif"
    imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=66, loop=0, format="GIF")
    os.replace(tmp, out)


def still(motion_path: str, out_png: str, *, t: float = 1.0, compare: str | None = None, smplx_model: str | None = None,
          size: int = 360) -> str:
    """The frame at ``t`` seconds as a PNG (the README's still)."""

    body = resolve_body_model(smplx_model)
    tracks = {"generated": load_motion(motion_path)}
    if compare:
        tracks["ground truth"] = load_motion(compare)
    target = int(round(t * FPS))
    n = min(m.num_frames for m in tracks.values())
    if target >= n:
        raise DataError(f"{motion_path}: {n / FPS:.2f} s long; no frame at {t} s")

    window = {k: dataclasses.replace(m, poses=m.poses[target:], trans=m.trans[target:], expressions=m.expressions[target:])
              for k, m in tracks.items()}
    frame = next(iter(_frames(window, 1, body, smplx_model, size, target)))
    os.makedirs(os.path.dirname(os.path.abspath(out_png)) or ".", exist_ok=True)
    Image.fromarray(frame).save(out_png)
    return out_png
