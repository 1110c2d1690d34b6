import os
import shutil

import numpy as np
import pytest

from magjax.body import default_body_model, foot_contact, forward_kinematics, split_parts
from magjax.body.geometry import axis_angle_to_rot6d
from magjax.core.errors import DataError
from magjax.data import prepare as prep_mod
from magjax.data.cache import FeatureCache
from magjax.data.prepare import prepare, window_starts
from magjax.features.text import PAD
from magjax.readers.beat2 import Beat2Corpus
from magjax.readers.configs import Beat2DataConfig, PrepareConfig

TINY = PrepareConfig(window=32, stride=16, n_mfcc=13)



def test_windows_follow_emage():
    np.testing.assert_array_equal(window_starts(100, 64, 20), [0, 20])
    np.testing.assert_array_equal(window_starts(104, 64, 20), [0, 20, 40])
    assert len(window_starts(63, 64, 20)) == 0


def test_cache_layout_and_shapes(tiny_cache):
    cache = FeatureCache(tiny_cache)
    m = cache.manifest
    assert m["splits"]["train"] == {"sequences": 2, "windows": 2 * len(window_starts(360, 32, 16)), "frames": 720}
    assert m["splits"]["test"]["windows"] == 2  # whole test sequences
    shapes = {k: tuple(v["shape"]) for k, v in m["features"].items()}
    assert shapes == {"upper": (78,), "hands": (180,), "lower": (61,), "mfcc": (13,), "onset_amp": (2,), "word_ids": ()}
    assert m["features"]["word_ids"]["dtype"] == "int32" and m["features"]["mfcc"]["rate"] == 30
    assert "librosa" in m["features"]["mfcc"]["provenance"]["extractor"]
    assert m["speakers"]["num_speakers"] == 25
    assert cache.array("train", "upper").shape == (720, 78)
    assert isinstance(cache.array("train", "upper"), np.memmap)
    assert not list(tiny_cache.rglob("*.tmp"))


def test_motion_and_text_are_aligned_with_the_source(tiny_cache, tiny_corpus):
    cache = FeatureCache(tiny_cache)
    seqs = cache.sequences("train")
    corpus = Beat2Corpus(tiny_corpus)
    body = default_body_model()
    vocab = cache.vocab()
    for info in seqs:
        seq = corpus.load(info["id"])
        n = info["frames"]
        sl = slice(info["offset"], info["offset"] + n)
        rot6d = axis_angle_to_rot6d(seq.motion.poses.reshape(-1, 55, 3))
        joints = forward_kinematics(body, seq.motion.poses, seq.motion.betas, seq.motion.expressions, seq.motion.trans)
        parts = split_parts(rot6d, seq.motion.trans, foot_contact(joints))
        for name in ("upper", "hands", "lower"):
            np.testing.assert_allclose(cache.array("train", name)[sl], np.asarray(parts[name])[:n], atol=1e-6)
        ids = cache.array("train", "word_ids")[sl]
        for t in range(0, n, 7):
            inside = [w for w in seq.words if w.start <= t / 30 <= w.end]
            expected = PAD if not inside[0].word else vocab.id(inside[0].word)
            assert ids[t] == expected
        assert info["speaker"] == seq.speaker.index


def test_missing_features_name_the_command(tiny_cache):
    cache = FeatureCache(tiny_cache)
    with pytest.raises(DataError, match=r"lacks hubert, clap_audio; add with: magjax prepare --data .* --features hubert --hubert-model "
                                        r"DIR --features clap"):
        cache.require(["upper", "hubert", "clap_audio"])
    with pytest.raises(DataError, match="no split 'extra'"):
        cache.require(["upper"], split="extra")


def test_cache_errors(tmp_path, tiny_cache, tiny_corpus):
    with pytest.raises(DataError, match="no feature cache.*magjax prepare"):
        FeatureCache(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{oops")
    with pytest.raises(DataError, match="corrupt manifest"):
        FeatureCache(bad)
    copy = tmp_path / "copy"
    shutil.copytree(tiny_cache, copy)
    with pytest.raises(DataError, match="different data selection"):
        prepare(Beat2DataConfig(root=str(tiny_corpus), speakers=(1,)), TINY, str(copy), progress=False)
    with pytest.raises(DataError, match="feature 'mfcc' was extracted with other settings"):
        prepare(Beat2DataConfig(root=str(tiny_corpus)), PrepareConfig(window=32, stride=16, n_mfcc=20), str(copy), progress=False)
    with pytest.raises(DataError, match="unknown features"):
        PrepareConfig(features=("motion", "wav2vec"))
    with pytest.raises(DataError, match="needs a HuBERT checkpoint"):
        PrepareConfig(features=("hubert",))


def test_bad_source_file_is_named(tmp_path, tiny_corpus):
    root = tmp_path / "root"
    shutil.copytree(tiny_corpus, root)
    (root / "smplxflame_30" / "2_bravo_0_1_1.npz").write_bytes(b"PK\x03\x04broken")
    with pytest.raises(DataError, match="2_bravo_0_1_1.npz: cannot read"):
        prepare(Beat2DataConfig(root=str(root)), TINY, str(tmp_path / "c"), progress=False)


def test_interrupted_prepare_resumes_without_redoing_finished_sequences(tmp_path, tiny_corpus, tiny_cache, monkeypatch):
    out = tmp_path / "c"
    real = prep_mod._compute
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(prep_mod, "_compute", flaky)
    with pytest.raises(KeyboardInterrupt):
        prepare(Beat2DataConfig(root=str(tiny_corpus)), TINY, str(out), progress=False)
    assert not (out / "manifest.json").exists()  # an interrupted cache never looks complete
    done = sorted(p for p in (out / "staging").rglob("upper.npy"))
    assert len(done) == 3
    stamps = {p: p.stat().st_mtime_ns for p in done}
    monkeypatch.setattr(prep_mod, "_compute", real)
    calls["n"] = 0
    prepare(Beat2DataConfig(root=str(tiny_corpus)), TINY, str(out), progress=False)
    assert all(p.stat().st_mtime_ns == t for p, t in stamps.items())
    for split in ("train", "val", "test"):
        for f in ("upper", "mfcc", "word_ids", "windows"):
            np.testing.assert_array_equal(np.load(out / split / f"{f}.npy"), np.load(tiny_cache / split / f"{f}.npy"))


def test_adding_a_feature_extends_the_cache(tmp_path, tiny_corpus, tiny_cache):
    out = tmp_path / "c"
    shutil.copytree(tiny_cache, out)
    before = (out / "train" / "upper.npy").stat().st_mtime_ns
    from magjax.testing.random_models import write_vec

    vec = write_vec(tmp_path / "w.vec", ["never", "about", "people"], dim=8)
    cfg = PrepareConfig(features=("motion", "mfcc", "onset_amp", "word_ids"), window=32, stride=16, n_mfcc=13,
                        word_vectors=str(vec))
    m = prepare(Beat2DataConfig(root=str(tiny_corpus)), cfg, str(out), progress=False)
    assert (out / "train" / "upper.npy").stat().st_mtime_ns == before  # consolidated files are kept
    cache = FeatureCache(out)
    assert cache.word_vectors().shape == (len(cache.vocab()), 8)
    words = cache.vocab().words[4:]  # past PAD, SOS, EOS, UNK
    given = {"never", "about", "people"}
    found = [w for w in words if w in given]
    assert found, "the tiny corpus says none of the .vec's words: the test checks nothing"
    assert m["word_vectors"]["provenance"]["missing_words"] == len(words) - len(found)
    table = cache.word_vectors()
    vec_rows = {line.split()[0]: np.asarray(line.split()[1:], np.float32) for line in vec.read_text().splitlines()[1:]}
    for w in found:  # a word the file has gets its vector from the file
        np.testing.assert_allclose(table[cache.vocab().id(w)], vec_rows[w], atol=1e-6)


@pytest.mark.torch
def test_prepare_with_hubert_and_clap(tmp_path, tiny_corpus):
    pytest.importorskip("transformers")
    from magjax.testing.random_models import make_random_clap, make_random_hubert

    hubert = make_random_hubert(tmp_path / "hubert")
    clap = make_random_clap(tmp_path / "clap", ["never about people really today"] * 20)
    from magjax.cli import main

    out = tmp_path / "c"
    code = main(["prepare", "--data", str(tiny_corpus), "--out", str(out), "--config", "configs/prepare.py:tiny",
                 "--features", "hubert,clap", "--hubert-model", str(hubert), "--clap-model", str(clap), "--no-progress"])
    assert code == 0
    cache = FeatureCache(out)
    assert cache.array("train", "hubert").shape == (720, 32)
    n_win = cache.manifest["splits"]["train"]["windows"]
    assert cache.array("train", "clap_audio").shape == (n_win, 16) and cache.array("train", "clap_text").shape == (n_win, 16)
    assert cache.array("test", "clap_audio").shape == (2, 16)
    prov = cache.features["hubert"]["provenance"]
    assert prov["model_path"] == os.path.abspath(hubert) and len(prov["weights_sha256"]) == 64 and prov["layer"] == 2
    assert cache.kind("clap_text") == "window"
    assert np.all(np.isfinite(cache.array("train", "hubert")))
