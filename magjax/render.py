"""``magjax render``: a skeleton video of a BEAT2-format motion, front and side views, audio muxed in.

Joint positions come from forward kinematics (the built-in skeleton, or an SMPL-X model file). Frames
are drawn with Pillow (lines per bone, thicker for the body, thin for the fingers) and encoded by the
ffmpeg binary of the ``imageio-ffmpeg`` wheel (H.264 + AAC), so nothing needs a system install. Without
ffmpeg (or with ``.gif`` as the output suffix) an animated GIF is written instead (no sound).

Dimension legend: T frames, 55 joints.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from magjax.body.skeleton import PARENTS
from magjax.errors import DataError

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


def draw_frames(tracks: dict[str, np.ndarray], size: int = 360):
    """Yield RGB frames [H, W, 3] uint8: for each track (name -> joints [T, 55, 3]) a front and a side
    panel of ``size`` x ``size`` pixels, tracks side by side; a fixed camera per panel over the clip."""
    from PIL import Image, ImageDraw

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
                d.text((x0 + 6, 4), f"{k} - {v}", fill=(90, 90, 90))
            d.text((6, size - 14), f"{t / 30:6.2f} s", fill=(90, 90, 90))
        yield np.asarray(img)


def render(motion_path: str, out: str, *, audio: str | None = None, compare: str | None = None, smplx_model: str | None = None,
           size: int = 360, max_seconds: float | None = None) -> dict:
    """Write ``out`` (.mp4 with sound when ffmpeg is there, else/or .gif); returns what was written."""
    from magjax.body import forward_kinematics, resolve_body_model
    from magjax.data.beat2 import load_motion

    body = resolve_body_model(smplx_model)
    motion = load_motion(motion_path)
    tracks = {"generated": motion}
    if compare:
        tracks["ground truth"] = load_motion(compare)
    n = min(m.num_frames for m in tracks.values())
    if max_seconds:
        n = min(n, int(max_seconds * 30))
    if n < 1:
        raise DataError(f"{motion_path}: no frames to render")
    joints = {k: np.asarray(forward_kinematics(body, m.poses[:n], m.betas, trans=m.trans[:n])) for k, m in tracks.items()}
    os.makedirs(os.path.dirname(os.path.abspath(out)) or ".", exist_ok=True)
    frames = draw_frames(joints, size)
    if out.lower().endswith(".gif") or not _have_ffmpeg():
        gif = out if out.lower().endswith(".gif") else os.path.splitext(out)[0] + ".gif"
        _write_gif(frames, gif)
        return {"path": gif, "frames": n, "seconds": n / 30, "audio": False}
    wav = None
    if audio:
        wav = _audio_for(audio, n / 30)
    try:
        _write_mp4(frames, out, (size * 2 * len(joints), size), wav)
    finally:
        if wav and wav != audio:
            os.unlink(wav)
    return {"path": out, "frames": n, "seconds": n / 30, "audio": bool(audio)}


def _have_ffmpeg() -> bool:
    try:
        import imageio_ffmpeg

        return os.path.exists(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception:
        return False


def _audio_for(path: str, seconds: float) -> str:
    """The audio cut to the video's length, as a temporary 16 kHz wav (ffmpeg reads it)."""
    import soundfile

    from magjax.data.audio import load_audio

    a = load_audio(path)[: int(round(seconds * 16000))]
    fd, tmp = tempfile.mkstemp(suffix=".wav")
    os.close(fd)
    soundfile.write(tmp, a, 16000)
    return tmp


def _write_mp4(frames, out: str, size: tuple[int, int], wav: str | None) -> None:
    import imageio_ffmpeg

    tmp = out + ".part.mp4"
    kw = dict(fps=30, codec="libx264", pix_fmt_out="yuv420p", macro_block_size=8, quality=7, ffmpeg_log_level="error")
    if wav:
        kw.update(audio_path=wav, audio_codec="aac", output_params=["-shortest"])
    writer = imageio_ffmpeg.write_frames(tmp, size, **kw)
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f))
    writer.close()
    os.replace(tmp, out)


def _write_gif(frames, out: str) -> None:
    from PIL import Image

    imgs = [Image.fromarray(f) for i, f in enumerate(frames) if i % 2 == 0]  # 15 fps keeps GIFs small
    tmp = out + ".part.gif"
    imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=66, loop=0, format="GIF")
    os.replace(tmp, out)


def still(motion_path: str, out_png: str, *, t: float = 1.0, compare: str | None = None, size: int = 360) -> str:
    """One frame as a PNG (the README's still)."""
    from PIL import Image

    from magjax.body import default_body_model, forward_kinematics
    from magjax.data.beat2 import load_motion

    body = default_body_model()
    tracks = {"generated": load_motion(motion_path)}
    if compare:
        tracks["ground truth"] = load_motion(compare)
    joints = {k: np.asarray(forward_kinematics(body, m.poses, m.betas, trans=m.trans)) for k, m in tracks.items()}
    frames = draw_frames(joints, size)
    target = int(t * 30)
    for i, f in enumerate(frames):
        if i == target:
            Image.fromarray(f).save(out_png)
            return out_png
    raise DataError(f"{motion_path}: shorter than {t} s")
