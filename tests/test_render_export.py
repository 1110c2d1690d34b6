"""magjax render (mp4 with sound, GIF fallback, side-by-side compare) and magjax export --format bvh."""

import numpy as np
import pytest

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.body.skeleton import JOINT_NAMES
from magjax.cli import main
from magjax.output.export import bvh_joint_positions, motion_to_bvh, read_bvh
from magjax.output.render import _have_ffmpeg
from magjax.readers.beat2 import load_motion


def _clip(tiny_corpus):
    return tiny_corpus / "smplxflame_30" / "1_alpha_0_1_1.npz", tiny_corpus / "wave16k" / "1_alpha_0_1_1.wav"


def _exported(tiny_corpus, tmp_path):
    """(the BVH ``magjax export`` writes of the test clip, read back; the clip's motion)."""
    npz, _ = _clip(tiny_corpus)
    out = tmp_path / "m.bvh"
    assert main(["export", "--format", "bvh", str(npz), "--out", str(out)]) == 0
    return read_bvh(str(out)), load_motion(npz)


def test_bvh_parses_back_to_the_same_joint_positions(tiny_corpus, tmp_path):
    bvh, motion = _exported(tiny_corpus, tmp_path)
    assert len(bvh["names"]) == 55 and bvh["motion"].shape == (motion.num_frames, 3 + 55 * 3)
    assert bvh["frame_time"] == pytest.approx(1 / 30, abs=1e-6)
    assert bvh["names"][0] == "pelvis" and set(bvh["names"]) == set(JOINT_NAMES)
    pos = bvh_joint_positions(bvh)
    order = [bvh["names"].index(n) for n in JOINT_NAMES]
    ref = joint_positions(default_body_model(), motion.poses, motion.betas, motion.trans)
    np.testing.assert_allclose(pos[:, order], ref, atol=1e-4)  # metres; the BVH is the same pose, frame by frame


def test_bvh_carries_the_jaw(tiny_corpus, tmp_path):
    """The jaw's channels hold its rotation frame by frame (no joint hangs below it, so positions cannot show it)."""
    from scipy.spatial.transform import Rotation

    bvh, motion = _exported(tiny_corpus, tmp_path)
    col = 3 + 3 * bvh["names"].index("jaw")
    got = Rotation.from_euler("ZXY", bvh["motion"][:, col : col + 3], degrees=True).as_matrix()
    want = Rotation.from_rotvec(motion.poses[:, 66:69]).as_matrix()
    assert np.abs(motion.poses[:, 66]).max() > 0.05  # the synthetic jaw opens
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_the_render_draws_the_jaw_opening(tiny_corpus):
    """The chin the skeleton render draws from the jaw drops as the jaw opens (a rotation about x), and the
    frame drawn changes where the jaw is."""
    from magjax.body.frames import drawn_joints
    from magjax.output.render import draw_frames

    body = default_body_model()
    closed = np.zeros((2, 165), np.float32)
    opened = closed.copy()
    opened[:, 66] = 0.4
    d0, d1 = drawn_joints(body, closed), drawn_joints(body, opened)
    c0, c1, j = d0[:, 55], d1[:, 55], d0[:, :55]
    np.testing.assert_allclose(j, joint_positions(body, closed), atol=1e-6)
    np.testing.assert_allclose(d1[:, :55], j, atol=1e-6)  # the jaw moves no joint: only the chin shows it
    assert c1[0, 1] < c0[0, 1] - 0.02 and c0[0, 1] < j[0, 22, 1]  # lower when open; below the jaw joint at rest
    assert c0[0, 2] > j[0, 22, 2]  # in front of it
    frames = [next(iter(draw_frames({"generated": d}, size=128))) for d in (d0, d1)]
    red = [np.argwhere((f[..., 0] > 150) & (f[..., 1] < 100) & (f[..., 2] < 100)) for f in frames]
    assert len(red[0]) and len(red[1]) and red[1][:, 0].max() > red[0][:, 0].max()  # the drawn jaw reaches lower


def test_bvh_scale_and_euler_order(tiny_corpus):
    motion = load_motion(_clip(tiny_corpus)[0])
    a, b = motion_to_bvh(motion, default_body_model()), motion_to_bvh(motion, default_body_model(), scale=100.0)
    line = lambda text, k: text.split("\n")[k]
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in a
    off_a = [float(v) for v in line(a, 7).split()[1:]]
    off_b = [float(v) for v in line(b, 7).split()[1:]]
    np.testing.assert_allclose(np.asarray(off_b), 100 * np.asarray(off_a), rtol=1e-4, atol=1e-5)


NO_FFMPEG = pytest.mark.skipif(not _have_ffmpeg(), reason="no ffmpeg (imageio-ffmpeg without its binary, none on PATH): "
                               "render writes GIFs; pip install imageio-ffmpeg's platform wheel, or put ffmpeg on PATH")


@NO_FFMPEG
def test_render_mp4_with_audio_and_compare(tiny_corpus, tmp_path, monkeypatch):
    import imageio_ffmpeg

    monkeypatch.setenv("IMAGEIO_FFMPEG_NO_PREVENT_SIGINT", "1")  # the reader below: no preexec_fn fork beside JAX's threads
    npz, wav = _clip(tiny_corpus)
    out = tmp_path / "v.mp4"
    assert main(["render", str(npz), "--audio", str(wav), "--compare", str(npz), "--out", str(out), "--seconds", "2", "--size", "160"]) == 0
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert n_frames == 60 and seconds == pytest.approx(2.0, abs=0.1)
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert meta["size"] == (160 * 4, 160)  # two tracks x front and side
    assert "aac" in meta.get("audio_codec", "aac") or meta.get("audio_codec") is None
    import subprocess

    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-i", str(out)], capture_output=True, text=True).stderr
    assert "Audio: aac" in probe and "Video: h264" in probe
    frame = np.frombuffer(next(reader), np.uint8).reshape(160, 640, 3)
    assert (frame < 200).any(axis=-1).mean() > 0.005  # the skeleton is drawn


def test_render_gif_fallback(tiny_corpus, tmp_path):
    from PIL import Image

    npz, _ = _clip(tiny_corpus)
    out = tmp_path / "v.gif"
    assert main(["render", str(npz), "--out", str(out), "--seconds", "1", "--size", "96"]) == 0
    img = Image.open(out)
    assert img.n_frames == 15 and img.size == (192, 96)


def test_render_still_png(tiny_corpus, tmp_path):
    from PIL import Image

    npz, _ = _clip(tiny_corpus)
    assert main(["render", str(npz), "--still", "1.5", "--size", "80", "--out", str(tmp_path / "s.png")]) == 0
    assert Image.open(tmp_path / "s.png").size == (160, 80)
    assert main(["render", str(npz), "--still", "99", "--out", str(tmp_path / "t.png")]) == 2  # past the end: named


def test_render_and_export_bad_inputs(tmp_path, capsys):
    assert main(["render", str(tmp_path / "none.npz"), "--out", str(tmp_path / "v.mp4")]) == 2
    assert "none.npz" in capsys.readouterr().err
    assert main(["export", "--format", "bvh", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.bvh")]) == 2


def test_render_mesh_with_an_smplx_model(tiny_corpus, smplx_model_file, tmp_path):
    pytest.importorskip("smplx")
    from PIL import Image

    npz, _ = _clip(tiny_corpus)
    out = tmp_path / "mesh.gif"
    assert main(["render", str(npz), "--smplx-model", str(smplx_model_file), "--seconds", "0.2", "--size", "64",
                 "--out", str(out)]) == 0
    gif = Image.open(out)
    assert gif.size == (128, 64) and gif.n_frames == 3
    pixels = np.asarray(gif.convert("RGB"))
    assert (pixels.sum(-1) < 600).mean() > 0.02  # filled, shaded faces (not just thin lines)


@NO_FFMPEG
def test_rendering_runs_no_fork_beside_jax_threads(tiny_corpus, tmp_path):
    """ffmpeg is started without a Python-level fork (``start_new_session``, no ``preexec_fn``): JAX's
    at-fork hook, which warns that a fork beside its threads may deadlock, never runs."""
    import os
    import warnings

    import jax.numpy as jnp

    from magjax.output.render import render

    float(jnp.ones(3).sum())  # JAX's threads are up
    forks = []
    os.register_at_fork(before=lambda: forks.append(1))
    npz, wav = _clip(tiny_corpus)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        info = render(str(npz), str(tmp_path / "v.mp4"), audio=str(wav), size=64, max_seconds=0.5)
    assert info["audio"] and (tmp_path / "v.mp4").stat().st_size > 1000
    assert not forks and not [w for w in caught if "fork" in str(w.message)]
