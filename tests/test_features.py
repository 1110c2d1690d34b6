import numpy as np
import pytest

from magjax.core.errors import DataError, ModelFileError
from magjax.features import audio as afeat
from magjax.features.text import PAD, UNK, Vocabulary, load_word_vectors, word_ids_per_frame
from magjax.readers.textgrid import WordInterval

SR, FPS = 16000, 30


def _bursts(minutes, every=7.3, seed=0):
    """Silence with 50 ms tone bursts starting at known times."""
    n = int(minutes * 60 * SR)
    audio = np.random.default_rng(seed).normal(scale=1e-4, size=n).astype(np.float32)
    starts = np.arange(1.0, minutes * 60 - 1, every)
    t = np.arange(int(0.05 * SR)) / SR
    for s in starts:
        i = int(round(s * SR))
        audio[i : i + len(t)] += 0.5 * np.sin(2 * np.pi * 800 * t)
    return audio, starts


def test_no_cumulative_drift_over_ten_minutes():
    audio, starts = _bursts(10.0)
    n = 10 * 60 * FPS
    amp = afeat.onset_amplitude(audio, SR, n)
    mf = afeat.mfcc(audio, SR, n, n_mfcc=13)
    assert amp.shape == (n, 2) and mf.shape == (n, 13)
    for s in starts:
        k = int(round(s * FPS))
        # amplitude (max|x| over the next 1024 samples) jumps exactly at the frame whose window reaches the burst
        rising = np.flatnonzero(amp[k - 3 : k + 4, 1] > 0.1)[0] + k - 3
        assert rising == int(np.ceil(s * FPS - 1024 / SR * FPS)) or abs(rising - (k - 1)) <= 1
        # MFCC energy (c0) peaks within the burst's frames
        peak = np.argmax(mf[k - 5 : k + 6, 0]) + k - 5
        assert k - 1 <= peak <= k + 2, (s, k, peak)
        # an onset is marked within a frame of the burst
        assert amp[k - 2 : k + 3, 0].max() == 1.0, s
    # the last bursts are as well aligned as the first ones (no drift): same offset pattern
    first = np.argmax(mf[int(round(starts[0] * FPS)) - 5 :][:11, 0])
    last = np.argmax(mf[int(round(starts[-1] * FPS)) - 5 :][:11, 0])
    assert abs(first - last) <= 1


def test_emage_533_samples_per_frame_would_drift():
    """The reason for the design: 16000 // 30 samples per frame loses 0.4 s over 10 minutes."""
    frames = 10 * 60 * FPS
    assert abs(frames * (16000 // 30) / SR - 600.0) > 0.35


def test_word_ids_follow_the_textgrid():
    words = [WordInterval(0.0, 0.5, ""), WordInterval(0.5, 1.0, "Hello,"), WordInterval(1.0, 1.5, "world"),
             WordInterval(1.5, 2.0, "zebra")]
    vocab = Vocabulary.build([words[:3]])
    assert vocab.words[:6] == ("<pad>", "<sos>", "<eos>", "<unk>", "hello", "world")
    ids = word_ids_per_frame(words, 75, vocab)
    assert ids.dtype == np.int32 and ids.shape == (75,)
    assert (ids[:15] == PAD).all()  # silence
    assert ids[15] == PAD  # t = 0.5 ends the silence and starts "Hello": the first interval wins (EMAGE)
    assert ids[16] == vocab.id("hello") == 4 and ids[29] == 4 and ids[30] == 4  # t = 1.0 is hello's end too
    assert ids[31] == 5 and ids[44] == 5
    assert ids[46] == UNK and ids[60] == UNK  # zebra is not in the vocabulary; 2.0 s is the end of zebra
    assert ids[61] == UNK  # after the last interval
    assert (word_ids_per_frame(None, 20, vocab) == PAD).all()  # no transcript: all PAD


def test_vocabulary_round_trip(tmp_path):
    vocab = Vocabulary.build([[WordInterval(0, 1, "big"), WordInterval(1, 2, "small!")]])
    vocab.save(str(tmp_path / "v.json"))
    assert Vocabulary.load(str(tmp_path / "v.json")) == vocab and vocab.id("SMALL") == 5
    (tmp_path / "bad.json").write_text('{"words": ["a"]}')
    with pytest.raises(DataError, match="must start with"):
        Vocabulary.load(str(tmp_path / "bad.json"))


def test_vec_word_vectors(tmp_path):
    from magjax.testing.random_models import write_vec

    vocab = Vocabulary.build([[WordInterval(0, 1, "big"), WordInterval(1, 2, "small"), WordInterval(2, 3, "odd")]])
    vec = write_vec(tmp_path / "w.vec", ["small", "big", "other"], dim=8)
    table, prov = load_word_vectors(str(vec), vocab)
    assert table.shape == (7, 8) and prov["missing_words"] == 1 and prov["dim"] == 8
    lines = {l.split()[0]: np.asarray(l.split()[1:], np.float32) for l in vec.read_text().splitlines()[1:]}
    np.testing.assert_array_equal(table[vocab.id("big")], lines["big"])
    np.testing.assert_array_equal(table[vocab.id("small")], lines["small"])
    again, _ = load_word_vectors(str(vec), vocab)
    np.testing.assert_array_equal(table, again)  # seeded
    (tmp_path / "bad.vec").write_text("big 0.1 0.2\n")
    with pytest.raises(DataError, match="'N D' header"):
        load_word_vectors(str(tmp_path / "bad.vec"), vocab)
    with pytest.raises(DataError, match="word vectors not found"):
        load_word_vectors(str(tmp_path / "none.bin"), vocab)


def test_fasttext_bin_word_vectors(tmp_path):
    pytest.importorskip("fasttext")
    from magjax.testing.random_models import make_random_fasttext

    model = make_random_fasttext(tmp_path / "ft.bin", ["big small people think big"] * 30)
    vocab = Vocabulary.build([[WordInterval(0, 1, "big"), WordInterval(1, 2, "unseen")]])
    table, prov = load_word_vectors(str(model), vocab)
    import fasttext

    ref = fasttext.load_model(str(model))
    assert table.shape == (6, 16)
    np.testing.assert_allclose(table[vocab.id("big")], ref.get_word_vector("big"))
    np.testing.assert_allclose(table[vocab.id("unseen")], ref.get_word_vector("unseen"))  # subword vector


@pytest.mark.torch
def test_hubert_chunks_tile_the_file(tmp_path):
    pytest.importorskip("transformers")
    from magjax.features.hubert import HubertFeatures
    from magjax.testing.random_models import make_random_hubert

    model = make_random_hubert(tmp_path / "hubert")
    ext = HubertFeatures(str(model), layer=1, chunk_seconds=10.0, batch_size=2)
    assert ext.dim == 32 and ext.stride == 320 and ext.field == 400 and ext.layer == 1
    audio = np.random.default_rng(0).normal(scale=0.1, size=SR * 45).astype(np.float32)
    feats, times = ext.frames(audio)
    np.testing.assert_allclose(times, (np.arange(len(times)) * 320 + 200) / SR)  # contiguous, no gap or repeat
    assert len(times) == (len(audio) - 400) // 320 + 1
    # away from chunk edges a chunked frame equals the same frame computed in a window around it
    ref, ref_times = ext.frames(audio[SR * 3 : SR * 8])
    k = int(np.argmin(np.abs(times - (3 + ref_times[100]))))
    assert np.abs(feats[k] - ref[100]).max() < 0.5 * np.abs(ref[100]).max()
    assert ext(audio, 45 * 30).shape == (1350, 32)
    with pytest.raises(ModelFileError, match="layer 5 out of range"):
        HubertFeatures(str(model), layer=5)
    with pytest.raises(ModelFileError, match="not found"):
        HubertFeatures(str(tmp_path / "none"))


@pytest.mark.torch
@pytest.mark.slow  # a random CLAP built and run in torch; the inner loop's prepare test embeds with one too
def test_clap_embedder(tmp_path):
    pytest.importorskip("transformers")
    from magjax.features.clap import ClapEmbedder
    from magjax.testing.random_models import make_random_clap

    model = make_random_clap(tmp_path / "clap", ["hello big world people today"] * 20)
    emb = ClapEmbedder(str(model), batch_size=2)
    assert emb.dim == 16 and len(emb.provenance["weights_sha256"]) == 64
    clips = [np.random.default_rng(i).normal(scale=0.1, size=34133).astype(np.float32) for i in range(3)]
    a = emb.embed_audio(clips, 16000)
    assert a.shape == (3, 16) and np.all(np.isfinite(a))
    np.testing.assert_allclose(emb.embed_audio(clips[:1], 16000), a[:1], rtol=1e-4, atol=1e-5)  # batching-invariant
    t = emb.embed_text(["hello world", "", "big people"])
    assert t.shape == (3, 16) and not np.allclose(t[0], t[2])
    with pytest.raises(ModelFileError, match="CLAP model directory not found"):
        ClapEmbedder(str(tmp_path / "none"))
