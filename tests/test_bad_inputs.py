"""A corpus of bad inputs, each answered by the CLI with one line that names the problem and the fix,
exit status 2, no traceback, and no output file; and awkward but valid audio, which must just work."""

import os
import pathlib
import tracemalloc

import numpy as np
import pytest
import soundfile

from magjax.cli import main
from magjax.readers.beat2 import load_motion


def _wav(path, samples, rate=16000, **kw):
    soundfile.write(path, samples, rate, **kw)
    return path


def _npz(path, **arrays):
    base = dict(poses=np.zeros((30, 165), np.float32), trans=np.zeros((30, 3), np.float32), betas=np.zeros(300, np.float32),
                expressions=np.zeros((30, 100), np.float32), mocap_frame_rate=np.array(30))
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


def _speech(tiny_corpus):
    audio, _ = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")
    return audio


def _with(samples, at, value):
    out = samples.copy()
    out[at] = value
    return out


def _truncated(path, src):
    data = pathlib.Path(src).read_bytes()
    pathlib.Path(path).write_bytes(data[: len(data) // 2])
    return path


def _corrupt_checkpoint(tmp):
    step = tmp / "ck" / "checkpoints" / "7"
    (step / "state").mkdir(parents=True)
    (step / "meta").mkdir()
    (step / "state" / "garbage").write_bytes(b"\x00" * 64)
    (step / "_CHECKPOINT_METADATA").write_text("{not json")
    return tmp / "ck"


def _take(tmp, corpus, name="take.npz", **arrays):
    """The test clip's own motion (the audio's length), with ``arrays`` replacing its keys."""
    src = dict(np.load(corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"))
    src.update(arrays)
    np.savez(tmp / name, **src)
    return str(tmp / name)


CLIP = "1_alpha_0_3_3.wav"
N_CLIP = 360  # its frames (12 s: the tiny corpus)

# (case id, builder(tmp, corpus, stage2) -> extra CLI args for `generate` or a full argv, expected message fragment)
CASES = [
    ("audio missing", lambda t, c, s: ["--audio", str(t / "none.wav")], "audio file not found"),
    ("audio empty file", lambda t, c, s: ["--audio", str(_empty(t / "empty.wav"))], "not a readable audio file"),
    ("audio zero samples", lambda t, c, s: ["--audio", str(_wav(t / "zero.wav", np.zeros(0, np.float32)))], "has no samples"),
    ("audio shorter than a frame", lambda t, c, s: ["--audio", str(_wav(t / "tick.wav", np.zeros(100, np.float32)))],
     "shorter than one motion frame"),
    ("not audio with a .wav name", lambda t, c, s: ["--audio", str(_text(t / "notes.wav"))], "not a readable audio file"),
    ("float audio with NaN", lambda t, c, s: ["--audio", str(_wav(t / "nan.wav", _with(_speech(c), 40_000, np.nan), subtype="FLOAT"))],
     "a non-finite sample (NaN or inf) at 2.500 s"),
    ("float audio with inf", lambda t, c, s: ["--audio", str(_wav(t / "inf.wav", _with(_speech(c), 16_000, np.inf), subtype="DOUBLE"))],
     "a non-finite sample (NaN or inf) at 1.000 s"),
    ("audio header claiming 10 hours", lambda t, c, s: ["--audio", str(_lying_flac(t / "long.flac", _speech(c)))],
     "long.flac: the audio file is damaged"),
    ("seed motion missing keys", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--seed-motion",
                                                  str(_npz(t / "nokeys.npz", trans=None))], "missing keys ['trans']"),
    ("seed motion wrong shape", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--seed-motion",
                                                 str(_npz(t / "shape.npz", poses=np.zeros((30, 100), np.float32)))],
     "'poses' must be [T, 165]"),
    ("seed motion NaN", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--seed-motion",
                                         str(_npz(t / "nan.npz", poses=np.full((30, 165), np.nan, np.float32)))], "NaN/Inf values"),
    ("seed motion truncated", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--seed-motion",
                                               str(_truncated(t / "cut.npz", c / "smplxflame_30" / "1_alpha_0_3_3.npz"))],
     "cannot read the npz"),
    ("TextGrid malformed", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--textgrid",
                                            str(_text(t / "bad.TextGrid"))],
     "malformed TextGrid"),
    ("TextGrid of another recording", lambda t, c, s: ["--audio", str(_wav(t / "long.wav", np.tile(_speech(c), 2))),
                                                       "--textgrid", str(c / "textgrid" / "1_alpha_0_3_3.TextGrid")],
     "the TextGrid spans 0-12.0 s but the audio lasts 24.0 s"),
    ("unknown speaker id", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--speaker", "99"],
     "unknown speaker '99'"),
    ("unknown speaker name", lambda t, c, s: ["--audio", str(c / "wave16k" / "1_alpha_0_3_3.wav"), "--speaker", "nobody"],
     "unknown speaker 'nobody'"),
    ("checkpoint missing", lambda t, c, s: ["generate", "--checkpoint", str(t / "nothing"), "--audio",
                                            str(c / "wave16k" / "1_alpha_0_3_3.wav")],
     "checkpoint directory not found"),
    ("checkpoint corrupt", lambda t, c, s: ["generate", "--checkpoint", str(_corrupt_checkpoint(t)), "--audio",
                                            str(c / "wave16k" / "1_alpha_0_3_3.wav")], "the checkpoint is damaged or incomplete"),
    ("stage-1 checkpoint for generate", lambda t, c, s: ["generate", "--checkpoint", str(s / "vae"), "--audio",
                                                         str(c / "wave16k" / "1_alpha_0_3_3.wav")],
     "generation needs a stage-2"),
    ("config override of an unknown key", lambda t, c, s: ["train", "vae", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data",
                                                           str(s / "cache"), "--workdir", str(t / "w"), "--config.train.stepz=3"],
     "unknown config key"),
    ("config override of the wrong type", lambda t, c, s: ["train", "vae", "--config", "configs/mtavae_beat2.py:vae,tiny", "--data",
                                                            str(s / "cache"), "--workdir", str(t / "w"), "--config.train.steps=many"],
     "train.steps"),
    ("hint of another length", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint", str(_npz(t / "short.npz"))],
     "30 frames, but the audio gives 360 (30 fps); trim or pad"),
    ("hint at a frame rate that is not 30", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                                             _take(t, c, mocap_frame_rate=np.array(24))], "cannot be subsampled to 30 fps"),
    ("hint with NaN", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                       _take(t, c, poses=np.full((N_CLIP, 165), np.nan, np.float32))], "NaN/Inf values"),
    ("hint npz of the wrong shape", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                                     _take(t, c, poses=np.zeros((N_CLIP, 99), np.float32))], "'poses' must be [T, 165]"),
    ("hint expressions of another width", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                                          _take(t, c, expressions=np.zeros((N_CLIP, 50), np.float32))],
     "'expressions' must be [360, 100]"),
    ("hint expressions with NaN", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                                   _take(t, c, expressions=np.full((N_CLIP, 100), np.nan, np.float32))],
     "'expressions' has 36000 NaN/Inf values"),
    ("hint expressions of another length", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint",
                                                            _take(t, c, expressions=np.zeros((N_CLIP - 1, 100), np.float32))],
     "'expressions' must be [360, 100]"),
    ("hint of an unknown part", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint", _take(t, c), "--hint-parts", "hands,feet"],
     "--hint-parts 'hands,feet': unknown part 'feet'; the model's parts are upper, hands, lower"),
    ("hint frames out of range", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint", _take(t, c), "--hint-frames",
                                                  "0:90,300:361"],
     "--hint-frames 300:361 is outside the motion's frames 0:360"),
    ("regenerate frames malformed", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint", _take(t, c), "--regenerate-frames",
                                                     "5-9"],
     "--regenerate-frames '5-9': give frame ranges as A:B"),
    ("hint flags without a hint", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint-parts", "hands"],
     "need --hint MOTION.npz"),
    ("keep and redo at once", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--hint", _take(t, c), "--hint-parts", "hands",
                                               "--regenerate-frames", "0:30"], "not both"),
    ("words twice", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--textgrid", str(c / "textgrid" / "1_alpha_0_3_3.TextGrid"),
                                     "--transcript", "hello"], "give --textgrid or --transcript, not both"),
    ("stream to a file that is not npz", lambda t, c, s: ["stream", "--checkpoint", str(s / "mmag"), "--audio", str(c / "wave16k" / CLIP),
                                                          "--out", str(t / "frames.json")], "frames.json: give a .npz path"),
    ("hint for a folder of audio", lambda t, c, s: ["--audio", str(c / "wave16k"), "--hint", _take(t, c)], "applies to one audio file"),
    ("render npz missing keys", lambda t, c, s: ["render", str(_npz(t / "r.npz", poses=None))], "missing keys ['poses']"),
    ("motion frame rate of zero", lambda t, c, s: ["render", str(_npz(t / "r.npz", mocap_frame_rate=np.array(0)))],
     "'mocap_frame_rate' is [0], not a frame rate"),
    ("motion frame rate negative", lambda t, c, s: ["render", str(_npz(t / "r.npz", mocap_frame_rate=np.array(-30)))],
     "'mocap_frame_rate' is [-30], not a frame rate"),
    ("motion frame rate a list", lambda t, c, s: ["render", str(_npz(t / "r.npz", mocap_frame_rate=np.array([30, 60])))],
     "'mocap_frame_rate' is [30, 60], not a frame rate"),
    ("motion frame rate as text", lambda t, c, s: ["render", str(_npz(t / "r.npz", mocap_frame_rate=np.array("30")))],
     "'mocap_frame_rate' holds <U2 values, not numbers"),
    ("motion poses as text", lambda t, c, s: ["render", str(_npz(t / "r.npz", poses=np.full((30, 165), "x")))],
     "'poses' holds <U1 values, not numbers"),
    ("motion of complex numbers", lambda t, c, s: ["render", str(_npz(t / "r.npz", trans=np.zeros((30, 3), np.complex64)))],
     "'trans' holds complex64 values, not numbers"),
    ("motion of pickled objects", lambda t, c, s: ["render", str(_pickled(t / "r.npz"))], "holds object values, not numbers"),
    ("motion header claiming a terabyte", lambda t, c, s: ["render", str(_lying_header(t / "r.npz"))],
     "'poses' claims a [1000000000, 165] array but its entry stores"),
    ("export avatar naming a local file", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"),
                                                           "--avatar", str(_hostile(t, "buffer naming a secret by absolute path"))],
     "names a file outside it"),
    ("export avatar with a parent cycle", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"),
                                                           "--avatar", str(_hostile(t, "a cycle of parents"))], "in a cycle of parents"),
    ("export avatar with a zero scale", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"),
                                                         "--avatar", str(_hostile(t, "zero scale on the hips"))], "zero scale"),
    ("export avatar a .gltf of text", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"),
                                                  "--avatar", str(_text(t / "a.gltf"))], "a.gltf: the JSON document is damaged"),
    ("transcript file not UTF-8", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--transcript",
                                                   "@" + str(_bytes(t / "words.txt", b"hello \xff\xfe"))],
     "not UTF-8 text (a byte at 6 is not)"),
    ("transcript file of 2 MB", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--transcript",
                                                 "@" + str(_sparse(t / "words.txt", 2 * 2**20))],
     "2.0 MB is not a transcript"),
    ("transcript file a folder", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--transcript", "@" + str(t)],
     "transcript file not found"),
    ("TextGrid of 100 MB", lambda t, c, s: ["--audio", str(c / "wave16k" / CLIP), "--textgrid",
                                            str(_sparse(t / "words.TextGrid", 100 * 2**20))],
     "100 MB is not a word alignment"),
    ("bone map not JSON", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"), "--avatar",
                                           str(_avatar(t)), "--bone-map", str(_text(t / "map.json"))], "cannot read the bone map"),
    ("bone map nested 100,000 deep", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"),
                                                      "--avatar", str(_avatar(t)), "--bone-map", str(_nested(t / "map.json"))],
     "cannot read the bone map (RecursionError"),
    ("bone map of 2 MB", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"), "--avatar",
                                          str(_avatar(t)), "--bone-map", str(_big_map(t / "map.json"))], "is not a bone map"),
    ("bone map a list", lambda t, c, s: ["export", "--format", "glb", str(c / "smplxflame_30" / "1_alpha_0_3_3.npz"), "--avatar",
                                         str(_avatar(t)), "--bone-map", str(_json(t / "map.json", ["hips", "Pelvis"]))],
     "a bone map is a JSON object"),
]


def _lying_flac(path, samples):
    """A FLAC of the speech whose STREAMINFO claims 10 hours (the header's 36-bit total-samples field)."""
    soundfile.write(path, samples, 16000)
    data = bytearray(path.read_bytes())
    field = int.from_bytes(data[21:26], "big")
    data[21:26] = ((field & ~((1 << 36) - 1)) | 16000 * 36000).to_bytes(5, "big")
    path.write_bytes(bytes(data))
    return path


def _bytes(path, data):
    path.write_bytes(data)
    return path


def _sparse(path, size):
    """A file of ``size`` bytes that takes no disk (a hole)."""
    with open(path, "wb") as fh:
        fh.truncate(size)
    return path


def _pickled(path):
    np.savez(path, poses=np.array([object()] * 30), trans=np.zeros((30, 3)), betas=np.zeros(300), expressions=np.zeros((30, 100)))
    return path


def _lying_header(path):
    """An npz whose poses header claims [10^9, 165] float32 (660 GB) over a few stored bytes."""
    import io
    import zipfile

    _npz(path, poses=None)
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(head, {"descr": "<f4", "fortran_order": False, "shape": (10**9, 165)})
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("poses.npy", head.getvalue() + b"\0" * 64)
    return path


def _avatar(tmp):
    from magjax.testing.avatars import write_avatar

    return write_avatar(tmp / "avatar.glb", "mixamo")


def _hostile(tmp, name):
    from hostile_avatars import variants

    secret = tmp / "secret.txt"
    secret.write_text("magjax-planted-secret\n")
    (data,) = [d for n, d, _ in variants(str(_avatar(tmp)), str(secret)) if n == name]
    (tmp / "hostile.glb").write_bytes(data)
    return tmp / "hostile.glb"


def _nested(path):
    path.write_text("[" * 100_000 + "]" * 100_000)
    return path


def _big_map(path):
    path.write_text('{"hips": "' + "x" * 2**21 + '"}')
    return path


def _json(path, value):
    import json

    path.write_text(json.dumps(value))
    return path


def _empty(path):
    path.write_bytes(b"")
    return path


def _text(path):
    path.write_text("these are meeting notes, not a recording\n")
    return path


@pytest.mark.parametrize("case,build,expected", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_answered_in_one_line(case, build, expected, stage2, tiny_corpus, tmp_path, capsys):
    args = build(tmp_path, tiny_corpus, stage2)
    out = tmp_path / "out.npz"
    if args[0] in ("generate", "train", "render", "stream", "export"):
        named = {"render": "out.mp4", "export": "out.glb"}.get(args[0], "")
        argv = args + ["--out", str(tmp_path / named)] if args[0] in ("render", "export") else args
        argv = argv + (["--out", str(out)] if args[0] == "generate" else [])
    else:
        argv = ["generate", "--checkpoint", str(stage2 / "mmag"), "--num-iter", "2", "--steps", "3", "--no-progress", *args, "--out",
                str(out)]
    capsys.readouterr()
    assert main(argv) == 2, case
    err = capsys.readouterr().err
    assert err.startswith("magjax: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert expected in err, err
    assert not out.exists() and not (tmp_path / "out.mp4").exists() and not (tmp_path / "out.glb").exists()
    assert not [f for f in os.listdir(tmp_path) if ".tmp" in f]


@pytest.mark.slow
def test_awkward_valid_audio_and_a_batch_of_twenty(stage2, tiny_corpus, tmp_path, capsys):
    """Silence, clipping, stereo and 8/22.05/44.1/48 kHz all generate the right number of frames; a folder
    of 20 files (two of them bad) writes every good one and a line per bad one, with memory that does not
    grow with the number of files."""
    import librosa

    speech = _speech(tiny_corpus)[: 16000 * 3]
    folder = tmp_path / "in"
    folder.mkdir()
    _wav(folder / "silence.wav", np.zeros(16000 * 2, np.float32))
    _wav(folder / "clipped.wav", np.clip(speech * 50, -1, 1))
    _wav(folder / "stereo.wav", np.stack([speech, 0.5 * speech], -1))
    for rate in (8000, 22050, 44100, 48000):
        _wav(folder / f"rate_{rate}.wav", librosa.resample(speech, orig_sr=16000, target_sr=rate), rate)
    for k in range(11):
        _wav(folder / f"clip_{k:02d}.wav", speech[: 16000 * (1 + k % 3)])
    _text(folder / "broken.wav")
    _empty(folder / "empty.wav")
    assert len(os.listdir(folder)) == 20
    args = ["generate", "--checkpoint", str(stage2 / "mmag"), "--num-iter", "2", "--steps", "3", "--no-progress"]
    # memory: the traced peak of a 20-file batch stays that of a 4-file batch (after a warm-up on the three
    # clip lengths, so that no compile runs under tracemalloc)
    small = tmp_path / "small"
    small.mkdir()
    (tmp_path / "warm").mkdir()
    for k in range(3):
        (tmp_path / "warm" / f"clip_{k}.wav").write_bytes((folder / f"clip_{k:02d}.wav").read_bytes())
    for name in ("silence.wav", "clipped.wav", "stereo.wav", "rate_48000.wav"):
        (small / name).write_bytes((folder / name).read_bytes())
    assert main(args + ["--audio", str(tmp_path / "warm"), "--out", str(tmp_path / "o_warm")]) == 0
    peaks = []
    for src, dst in ((small, "o_small"), (folder, "o_all")):
        tracemalloc.start()
        code = main(args + ["--audio", str(src), "--out", str(tmp_path / dst)])
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert code == 1
    err = capsys.readouterr()
    assert "18 of 20 files generated" in err.out
    assert "broken.wav: " in err.err and "empty.wav: " in err.err and "Traceback" not in err.err
    frames = {f: load_motion(tmp_path / "o_all" / f).num_frames for f in os.listdir(tmp_path / "o_all")}
    assert len(frames) == 18 and frames["silence.npz"] == 60 and frames["clipped.npz"] == frames["stereo.npz"] == 90
    assert all(frames[f"rate_{r}.npz"] in (89, 90) for r in (8000, 22050, 44100, 48000))  # resampling may round a sample down
    assert peaks[1] < 1.5 * peaks[0] + 5e6, f"batch memory grew with the number of files: {peaks}"
