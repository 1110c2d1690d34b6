import itertools
import shutil

import numpy as np
import pytest
import soundfile

from magjax.core.errors import DataError
from magjax.readers import beat2
from magjax.readers.beat2 import Beat2Corpus, ClipId, Motion, emotion_of, load_motion, save_motion
from magjax.readers.speakers import BEAT2_SPEAKER_NAMES, SpeakerSet, emage_speaker_index


def _motion(t=60):
    rng = np.random.default_rng(0)
    return Motion(rng.normal(size=(t, 165)).astype(np.float32), rng.normal(size=(t, 3)).astype(np.float32),
                  np.zeros(300, np.float32), np.zeros((t, 100), np.float32))


@pytest.fixture
def corpus_copy(tiny_corpus, tmp_path):
    root = tmp_path / "root"
    shutil.copytree(tiny_corpus, root)
    return root


def test_reader_on_synthetic_corpus(tiny_corpus):
    corpus = Beat2Corpus(tiny_corpus)
    assert len(corpus) == 6
    assert corpus.ids("test") == ["1_alpha_0_3_3", "2_bravo_0_3_3"]
    assert corpus.ids(("train", "val"), speakers=["bravo"]) == ["2_bravo_0_1_1", "2_bravo_0_2_2"]
    assert corpus.ids(speakers=[1]) == ["1_alpha_0_1_1", "1_alpha_0_2_2", "1_alpha_0_3_3"]
    seq = corpus.load("2_bravo_0_1_1")
    assert seq.split == "train" and seq.speaker.id == 2 and seq.speaker.index == emage_speaker_index(2) == 1
    assert seq.motion.poses.shape == (360, 165) and seq.motion.poses.dtype == np.float32
    assert seq.motion.trans.shape == (360, 3) and seq.motion.betas.shape == (300,)
    assert seq.motion.expressions.shape == (360, 100) and seq.motion.fps == 30
    assert seq.sample_rate == 16000 and seq.audio.shape == (360 * 16000 // 30,)
    assert seq.duration == 12.0 and seq.emotion == "neutral"
    assert any(w.word for w in seq.words) and all(a.end <= b.start + 1e-6 for a, b in itertools.pairwise(seq.words))
    summary = corpus.summary()
    assert [r["split"] for r in summary] == ["train", "train", "val", "val", "test", "test"]
    assert all(r["frames"] == 360 and r["no_textgrid"] == 0 and r["face"] == 1 for r in summary)


def test_save_motion_round_trip_and_beat2_keys(tmp_path):
    path = tmp_path / "1_wayne_0_1_1.npz"
    m = _motion()
    save_motion(path, m)
    with np.load(path) as d:
        assert set(d.files) == {"poses", "trans", "betas", "expressions", "model", "gender", "mocap_frame_rate"}
        assert str(d["model"]) == "smplx2020" and int(d["mocap_frame_rate"]) == 30
    back = load_motion(path)
    np.testing.assert_array_equal(back.poses, m.poses)
    np.testing.assert_array_equal(back.trans, m.trans)


def _write(path, **arrays):
    base = dict(poses=np.zeros((30, 165)), trans=np.zeros((30, 3)), betas=np.zeros(300), expressions=np.zeros((30, 100)))
    base.update(arrays)
    np.savez(path, **{k: v for k, v in base.items() if v is not None})
    return path


@pytest.mark.parametrize(
    "arrays, message",
    [
        (dict(trans=None), r"missing keys \['trans'\]"),
        (dict(poses=np.zeros((30, 156))), r"'poses' must be \[T, 165\]"),
        (dict(trans=np.zeros((29, 3))), r"'trans' must be \[30, 3\]"),
        (dict(expressions=np.zeros((31, 100))), r"'expressions' must be \[30, 100\]"),
        (dict(expressions=np.zeros((30, 50))), r"'expressions' must be \[30, 100\].*got \[30, 50\]; pad"),
        (dict(expressions=np.full((30, 100), np.nan)), "'expressions' has 3000 NaN/Inf"),
        (dict(poses=np.full((30, 165), np.nan)), "'poses' has 4950 NaN/Inf"),
        (dict(trans=np.full((30, 3), np.inf)), "'trans' has 90 NaN/Inf"),
        (dict(poses=np.zeros((0, 165)), trans=np.zeros((0, 3)), expressions=np.zeros((0, 100))), "no frames"),
        (dict(mocap_frame_rate=np.asarray(25)), "25 fps cannot be subsampled"),
    ],
)
def test_motion_errors_name_file_and_problem(tmp_path, arrays, message):
    path = _write(tmp_path / "m.npz", **arrays)
    with pytest.raises(DataError, match=message) as err:
        load_motion(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_truncated_and_non_npz_files(tmp_path):
    good = _write(tmp_path / "good.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:200])
    with pytest.raises(DataError, match="truncated or not an npz"):
        load_motion(cut)
    fake = tmp_path / "fake.npz"
    fake.write_text("not a zip")
    with pytest.raises(DataError, match="cannot read"):
        load_motion(fake)
    with pytest.raises(DataError, match="not found"):
        load_motion(tmp_path / "absent.npz")
    obj = tmp_path / "obj.npz"
    np.savez(obj, poses=np.asarray([None, 1], dtype=object), trans=np.zeros(1), betas=np.zeros(1), expressions=np.zeros(1))
    with pytest.raises(DataError, match="'poses' holds object values, not numbers"):
        load_motion(obj)  # refused from its header: nothing is unpickled


def test_60fps_motion_is_subsampled(tmp_path):
    poses = np.arange(60 * 165, dtype=np.float64).reshape(60, 165)
    path = _write(tmp_path / "m.npz", poses=poses, trans=np.zeros((60, 3)), expressions=np.zeros((60, 100)),
                  mocap_frame_rate=np.asarray(60))
    m = load_motion(path)
    assert m.num_frames == 30
    np.testing.assert_array_equal(m.poses, poses[::2].astype(np.float32))


def test_stereo_44k_audio_is_resampled_and_mixed(corpus_copy, caplog):
    clip = "1_alpha_0_1_1"
    path = corpus_copy / "wave16k" / f"{clip}.wav"
    mono, sr = soundfile.read(path, dtype="float32")
    t = np.arange(int(12.0 * 44100)) / 44100
    tone = 0.5 * np.sin(2 * np.pi * 440 * t)
    soundfile.write(path, np.stack([tone, tone], -1), 44100)
    with caplog.at_level("INFO", logger="magjax.readers.audio"):
        seq = Beat2Corpus(corpus_copy).load(clip)
    assert "mixing 2 channels down to mono" in caplog.text and "resampling 44100 Hz -> 16000 Hz" in caplog.text
    assert seq.audio.ndim == 1 and abs(seq.audio.shape[0] - 12 * 16000) <= 1
    spectrum = np.abs(np.fft.rfft(seq.audio))
    assert abs(np.argmax(spectrum) * 16000 / seq.audio.shape[0] - 440) < 2


def test_bad_audio_files(corpus_copy):
    clip = "1_alpha_0_1_1"
    path = corpus_copy / "wave16k" / f"{clip}.wav"
    path.write_bytes(b"RIFF....this is not audio")
    with pytest.raises(DataError, match="not a readable audio file"):
        Beat2Corpus(corpus_copy).load(clip)
    soundfile.write(path, np.zeros((0,), np.float32), 16000)
    with pytest.raises(DataError, match="no samples"):
        Beat2Corpus(corpus_copy).load(clip)
    path.unlink()
    with pytest.raises(DataError, match="audio file not found"):
        Beat2Corpus(corpus_copy).load(clip)
    assert Beat2Corpus(corpus_copy).load(clip, audio=False).audio is None


def test_textgrid_problems(corpus_copy):
    clip = "1_alpha_0_1_1"
    tg = corpus_copy / "textgrid" / f"{clip}.TextGrid"
    tg.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = oops\n')
    with pytest.raises(DataError, match="malformed TextGrid"):
        Beat2Corpus(corpus_copy).load(clip)
    from magjax.readers.textgrid import WordInterval, write_word_intervals

    write_word_intervals(tg, [WordInterval(1.0, 30.0, "long")], 30.0)
    with pytest.raises(DataError, match="belongs to another recording"):
        Beat2Corpus(corpus_copy).load(clip)
    tg.unlink()
    assert Beat2Corpus(corpus_copy).load(clip).words is None  # transcripts are optional


def test_split_file_problems(tmp_path, corpus_copy):
    with pytest.raises(DataError, match="data root not found.*make-data synthetic"):
        Beat2Corpus(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no train_test_split.csv"):
        Beat2Corpus(tmp_path / "empty")
    csv = corpus_copy / "train_test_split.csv"
    csv.write_text("id,type\n1_alpha_0_1_1,training\n")
    with pytest.raises(DataError, match="type 'training'"):
        Beat2Corpus(corpus_copy)
    csv.write_text("name,split\n")
    with pytest.raises(DataError, match="needs columns 'id' and 'type'"):
        Beat2Corpus(corpus_copy)
    csv.write_text("id,type\nscott_take1,train\n")
    with pytest.raises(DataError, match="not <speaker id>_<name>"):
        Beat2Corpus(corpus_copy)


def test_unknown_speakers(corpus_copy):
    corpus = Beat2Corpus(corpus_copy)
    with pytest.raises(DataError, match="unknown speaker 'zed'.*1 \\(alpha\\)"):
        corpus.ids(speakers=["zed"])
    with pytest.raises(DataError, match="unknown split"):
        corpus.ids("testing")
    (corpus_copy / "speakers.json").unlink()  # now the BEAT2 table applies: id 1 is "wayne"
    with pytest.raises(DataError, match="named 'wayne' in this corpus, not 'alpha'"):
        Beat2Corpus(corpus_copy).load("1_alpha_0_1_1")
    with pytest.raises(DataError, match="unknown BEAT2 speaker id 8"):
        emage_speaker_index(8)


def test_emage_speaker_mapping_is_a_bijection_onto_25():
    idx = {i: emage_speaker_index(i) for i in BEAT2_SPEAKER_NAMES}
    assert sorted(idx.values()) == list(range(25))
    assert (idx[1], idx[2], idx[7], idx[30], idx[9], idx[28], idx[27], idx[20], idx[25]) == (0, 1, 6, 7, 8, 13, 18, 19, 24)
    s = SpeakerSet.beat2()
    assert s.lookup("scott").id == 2 and s.lookup("2").name == "scott" and s.lookup(30).index == 7


def test_clip_ids_and_emotions():
    assert ClipId.parse("2_scott_0_65_65") == ClipId(2, "scott", 0, 65, 65)
    assert [emotion_of(0, c) for c in (1, 64, 65, 73, 81, 87, 95, 103, 111, 118)] == [
        "neutral", "neutral", "happiness", "anger", "sadness", "contempt", "surprise", "fear", "disgust", "disgust"]
    assert emotion_of(1, 70) == "neutral"  # conversations carry no emotion label
    assert beat2.EMOTIONS[0] == "neutral"


def test_info_describes_a_motion_file(tmp_path, capsys):
    """``magjax info take.npz``: the file's own frames and rate, its arrays, what moves, its model fields and the
    commands that take it; a file that is not a motion is the loader's one line."""
    from magjax.cli import main

    poses = np.zeros((120, 165))
    poses[:, 40 * 3:55 * 3] = np.linspace(0, 0.5, 120)[:, None]  # the right hand moves, nothing else
    take = _write(tmp_path / "take.npz", poses=poses, trans=np.zeros((120, 3)), expressions=np.zeros((120, 100)),
                  mocap_frame_rate=np.array(120), model=np.array("smplx2020"), gender=np.array("female"))
    assert main(["info", str(take)]) == 0
    out = capsys.readouterr().out
    assert f"{take}: a BEAT2-format SMPL-X motion, 120 frames at 120 fps (1.0 s; 30 frames at 30 fps as magjax reads it)" in out
    assert "poses [120, 165]" in out and "moving: right hand; face: no (zero expressions); translation: none" in out
    assert "model: smplx2020, gender: female" in out and f"magjax view {take}" in out
    bad = _write(tmp_path / "bad.npz", mocap_frame_rate=np.array(0))
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'mocap_frame_rate' is [0], not a frame rate" in err
