"""LiveHubert: HuBERT over a live stream, its front-end once per sample, the transformer over a bounded context."""

import numpy as np
import pytest

pytest.importorskip("transformers")

from magjax.core.conventions import SAMPLES_PER_FRAME  # noqa: E402
from magjax.features.hubert import HubertFeatures  # noqa: E402
from magjax.features.live_hubert import LiveHubert  # noqa: E402
from magjax.generation.engine import FeatureGrid  # noqa: E402


@pytest.fixture(scope="module")
def hubert_dir(tmp_path_factory):
    from magjax.testing.random_models import make_random_hubert

    return str(make_random_hubert(tmp_path_factory.mktemp("live_hubert") / "hubert"))


@pytest.fixture(scope="module")
def layer_norm_dir(tmp_path_factory):
    """A tiny HuBERT with the large models' front-end (LayerNorm in every conv layer, pre-LN transformer)."""
    import torch
    import transformers

    torch.manual_seed(1)
    cfg = transformers.HubertConfig(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=37,
                                    conv_dim=(16,) * 7, num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=2,
                                    feat_extract_norm="layer", do_stable_layer_norm=True)
    out = tmp_path_factory.mktemp("live_hubert_ln") / "hubert"
    transformers.HubertModel(cfg).eval().save_pretrained(out)
    transformers.Wav2Vec2FeatureExtractor(do_normalize=True, sampling_rate=16000).save_pretrained(out)
    return str(out)


def _speechlike(seconds: float, seed: int = 0) -> np.ndarray:
    """Bursts of noise at syllable rate with an offset (the statistics the normalisations see vary over time)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 16000)
    envelope = np.repeat(rng.uniform(0.05, 1.0, size=n // 3200 + 1), 3200)[:n]
    return (0.02 + 0.3 * envelope * rng.normal(size=n)).astype(np.float32)


def _stream(live: LiveHubert, audio: np.ndarray, grid: FeatureGrid, n: int) -> np.ndarray:
    """Frames 0..n-1, chunk by chunk as ``FeatureChunker`` cuts them (a chunk's audio and its context)."""
    out, k = [], 0
    while (f0 := grid.chunk(k)[0]) < n:
        f1 = min(grid.chunk(k)[1], n)
        a_frame, b_frame = max(0, f0 - grid.left), min(n, f1 + grid.right)
        out.append(live(audio[int(round(a_frame * SAMPLES_PER_FRAME)): int(round(b_frame * SAMPLES_PER_FRAME))], a_frame, b_frame, f0, f1))
        k += 1
    return np.concatenate(out)


@pytest.mark.parametrize("which", ["group", pytest.param("layer", marks=pytest.mark.slow)])
def test_one_chunk_is_the_offline_forward(which, hubert_dir, layer_norm_dir):
    """The whole audio as one chunk: the stream's statistics are the segment's, so the features are the offline
    forward's (GroupNorm with the waveform's normalisation folded into it; the LayerNorm front-end)."""
    hf = HubertFeatures(hubert_dir if which == "group" else layer_norm_dir)
    audio = _speechlike(5.0)
    n = 150
    offline = hf(audio, n)
    live = LiveHubert(hf, context=2.0)
    np.testing.assert_allclose(live(audio, 0, n, 0, n), offline, rtol=0, atol=1e-4 * np.abs(offline).max())


def test_front_end_once_per_sample_and_bounded_shapes(hubert_dir, monkeypatch):
    """Live chunks at a 0.5-s hop with 2 s of context: the front-end sees each sample about once (a per-chunk
    forward would see each five times), and a 20-s stream compiles a bounded set of programs."""
    hf = HubertFeatures(hubert_dir)
    live = LiveHubert(hf, context=2.0)
    programs = live._programs  # shared by every extractor of this config in the process: count what this stream adds
    cached = lambda: [f._cache_size() for f in (programs.conv0, programs.after, programs.head)]
    before = cached()
    seen = []
    padded = live._padded
    monkeypatch.setattr(live, "_padded", lambda x: seen.append(len(x)) or padded(x))
    audio = _speechlike(20.0)
    n = 600
    grid = FeatureGrid.live(64, 15, 60, 0)
    feats = _stream(live, audio, grid, n)
    assert feats.shape == (n, hf.dim) and np.all(np.isfinite(feats))
    assert sum(seen) < 1.1 * len(audio)
    sizes = cached()
    assert max(a - b for a, b in zip(sizes, before, strict=True)) <= 3
    assert len(live.feats) <= (2.0 + 2.5) * 50  # only the frames later chunks still need are held
    again = LiveHubert(hf, context=2.0)  # another stream of the same layout: the same programs, nothing compiled
    np.testing.assert_array_equal(_stream(again, audio, grid, n), feats)
    assert cached() == sizes


def test_stream_is_closer_to_offline_than_chunk_forwards(hubert_dir):
    """Against the offline features of the same audio, the stream's chunks (the offline frame phase, running
    statistics) are closer than each chunk's own forward at the same context (its frames start at the chunk's
    audio, between the offline grid's, and its statistics are of 2.5 s)."""
    hf = HubertFeatures(hubert_dir)
    audio = _speechlike(20.0, seed=1)
    n = 600
    offline = hf(audio, n)
    grid = FeatureGrid.live(64, 15, 60, 0)
    live = _stream(LiveHubert(hf, context=2.0), audio, grid, n)

    class PerChunk:  # the per-chunk forward, as ``Generator.chunk_features`` runs it without a LiveHubert
        def __call__(self, seg, a_frame, b_frame, f0, f1):
            return hf(seg, b_frame - a_frame)[f0 - a_frame: f1 - a_frame]

    chunked = _stream(PerChunk(), audio, grid, n)
    err = lambda x: np.mean(np.linalg.norm(x[60:] - offline[60:], axis=1) / np.linalg.norm(offline[60:], axis=1))
    assert err(live) < 0.7 * err(chunked)


def test_bad_layouts():
    class Torch:
        backend = "torch"

    with pytest.raises(ValueError, match="flax HuBERT backend"):
        LiveHubert(Torch(), 1.0)


def test_a_gap_between_chunks_is_refused(hubert_dir):
    hf = HubertFeatures(hubert_dir)
    live = LiveHubert(hf, context=1.0)
    audio = _speechlike(3.0)
    live(audio[:16000], 0, 30, 0, 30)
    with pytest.raises(ValueError, match="must overlap or touch"):
        live(audio[32000:40000], 60, 75, 60, 75)
    with pytest.raises(ValueError, match=">= 0 seconds"):
        LiveHubert(hf, context=-1.0)
