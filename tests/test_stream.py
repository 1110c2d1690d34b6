"""Live gestures (magjax.generation.stream): the streamed motion against offline generation, latency,
bad streams."""

import numpy as np
import pytest
import soundfile

from magjax.core.errors import DataError
from magjax.core.live import LiveConfig
from magjax.generation.sampling import SamplerConfig

FAST = SamplerConfig(num_iter=3, diffusion_steps="5")
WINDOW_HOP = LiveConfig(0.25, hop=None)  # live chunks, a window every window hop


@pytest.fixture(scope="module")
def gen(stage2):
    from magjax.generation.generator import Generator

    g = Generator.load(str(stage2 / "mmag"))
    g.CHUNK_FRAMES = 120  # 4-s feature chunks (offline and streamed alike): a 12-s clip crosses the grid
    return g


@pytest.fixture(scope="module")
def audio(tiny_corpus):
    return soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")[0]


def _stream(gen, audio, block, pulled_at=None, **kw):
    """The stream's frames pushing ``block`` samples at a time and pulling after each push, and how many came
    before the end. Its clock reads 10 s x the block's index (``pulled_at``: each frame's index -> the block
    index it was pulled after, the last block's + 1 for those of ``finish``)."""
    from magjax.generation.stream import Frames, GestureStream

    now = [0.0]
    st = GestureStream(gen, speaker=1, sampler=FAST, seed=7, clock=lambda: now[0], **{"live": None, **kw})
    got, early = [], 0
    for n, i in enumerate(range(0, len(audio), block)):
        now[0] = 10.0 * n
        st.push(audio[i: i + block])
        got.append(st.pull())
        early += len(got[-1])
        if pulled_at is not None:
            pulled_at.update({int(f): n for f in got[-1].index})
    now[0] = 10.0 * -(-len(audio) // block)
    st.finish()
    got.append(st.pull())
    if pulled_at is not None:
        pulled_at.update({int(f): -(-len(audio) // block) for f in got[-1].index})
    return Frames.concat(got), early


@pytest.mark.parametrize("block,seconds", [(1, 3.0), (1234, None), (160_000, None)])
def test_streamed_motion_equals_offline_generation(gen, audio, block, seconds):
    """With the offline feature grid (``live=None``) the stream gives ``generate``'s motion at the
    same seed, frame for frame, whatever the block size (1 sample to 10 s); frames arrive in order and
    before the end of the stream when the audio is longer than a chunk."""
    x = audio if seconds is None else audio[: int(16000 * seconds)]
    offline = gen.generate(x, speaker=1, seed=7, sampler=FAST)
    pulled_at = {}
    frames, early = _stream(gen, x, block, pulled_at)
    np.testing.assert_array_equal(frames.index, np.arange(offline.num_frames))
    np.testing.assert_allclose(frames.poses, offline.poses, rtol=0, atol=1e-4)
    np.testing.assert_allclose(frames.trans, offline.trans, rtol=0, atol=1e-4)
    # a frame's latency: from the push whose block completed its audio (samples up to ceil((f + 1) * 16000 / 30))
    # to the pull that gave it, on the stream's clock (10 s per block)
    blocks = -(-len(x) // block)
    done = np.minimum(-(-np.ceil((frames.index + 1) * 16000 / 30).astype(int) // block) - 1, blocks - 1)
    expected = 10.0 * (np.asarray([pulled_at[int(f)] for f in frames.index]) - done)
    np.testing.assert_array_equal(frames.latency_s, expected)
    assert expected.min() >= 0
    if seconds is None:
        assert early > 0  # frames handed out while audio was still coming


def test_generate_live_honours_the_seed_motion_and_refuses_a_hint(gen, audio, tiny_corpus):
    """``generate_live`` seeds the stream's first window with a request's ``seed_parts`` (on the offline
    grid: ``generate``'s motion with that seed), and a request with a hint is refused, not run without it."""
    from magjax.generation.generator import Request
    from magjax.generation.hints import make_hint
    from magjax.generation.stream import generate_live
    from magjax.readers.beat2 import Motion, load_motion

    x = audio[: 16000 * 3]
    take = load_motion(str(tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"))
    seed_parts = {k: v[:, :30] for k, v in gen.motion_parts(take).items()}
    offline = gen.generate(x, speaker=1, seed=7, sampler=FAST, seed_parts=seed_parts)
    streamed, = generate_live(gen, [Request([x], len(x), 1, seed=7, seed_parts=seed_parts)], FAST, live=None)
    np.testing.assert_allclose(streamed.poses, offline.poses, rtol=0, atol=1e-4)
    assert np.abs(offline.poses - gen.generate(x, speaker=1, seed=7, sampler=FAST).poses).max() > 1e-3  # the seed mattered
    n = offline.num_frames
    hint = make_hint(gen, Motion.from_poses(take.poses[:n], take.trans[:n]), n, parts=("hands",))
    with pytest.raises(DataError, match="a live stream takes no hint"):
        generate_live(gen, [Request([x], len(x), 1, hint=hint)], FAST)


def test_live_right_context_gives_frames_early(gen, audio, monkeypatch):
    """A small right context: the first window's frames are final as soon as its audio and 0.25 s more
    have arrived, each frame no later than one window hop plus the contexts after its audio."""
    from magjax.generation.stream import GestureStream

    widths = []
    forward = gen.hubert._forward
    monkeypatch.setattr(gen.hubert, "_forward", lambda batch, lengths, width=None: widths.append(width) or forward(batch, lengths, width))
    st = GestureStream(gen, speaker=1, sampler=FAST, seed=7, live=LiveConfig(0.25, hop=None, hubert_context=None))
    L, hop = st.length, st.hop
    need = int(np.ceil((L + st.right + 1) * 16000 / 30)) + 1  # frames 0..L-1, the right context, one frame more
    st.push(audio[:need])
    first = st.pull()
    assert len(first) == L - gen.model.codec.context and first.index[0] == 0
    st.push(audio[need:])
    st.finish()
    rest = st.pull()
    assert rest.index[0] == len(first) and rest.index[-1] == int(len(audio) / 16000 * 30) - 1
    assert set(widths) == {int(np.ceil(st.grid.widest * 16000 / 30))}  # every live chunk: one HuBERT shape
    offline = gen.generate(audio, speaker=1, seed=7, sampler=FAST)
    live = np.concatenate([first.poses, rest.poses])
    assert live.shape == offline.poses.shape and np.all(np.isfinite(live))
    diff = np.abs(live - offline.poses)
    assert diff.max() > 0  # live features differ near chunk edges
    # ... yet it is the same motion: much closer to offline at its seed than offline at another seed is
    other = gen.generate(audio, speaker=1, seed=8, sampler=FAST)
    assert diff.mean() < 0.5 * np.abs(other.poses - offline.poses).mean()
    assert hop == L - gen.model.seed_frames


def _causal(gen):
    """The same run read with causal decoders (``VAEConfig.causal_decoder``: the same weights, no look-ahead)."""
    import dataclasses

    codec = gen.model.codec
    causal = dataclasses.replace(codec, cfg=dataclasses.replace(codec.cfg, vae=dataclasses.replace(codec.cfg.vae, causal_decoder=True)))
    return dataclasses.replace(gen, model=dataclasses.replace(gen.model, codec=causal), samplers={}, _rest={}, _jitted={})


@pytest.mark.parametrize("causal", [False, True])
def test_short_hops_hand_each_frame_out_a_hop_after_its_audio(gen, audio, causal):
    """``hop``: windows every 3 frames, each sampling its last 3 with the rest known. Pushed a frame of audio at a
    time (right context 0), every frame comes out, once and in order, as soon as the audio reaches the end of
    its hop plus the decoders' look-ahead (8 tokens; none with a causal decoder), the first one too; one
    compiled window sampler; and the motion is the run's, not the seed pose held."""
    from magjax.generation.stream import Frames, GestureStream

    g = _causal(gen) if causal else gen
    look = g.model.codec.lookahead
    assert look == (0 if causal else 8)
    st = GestureStream(g, speaker=1, sampler=FAST, seed=7, live=LiveConfig(0.0, hop=0.1))
    assert st.hop == 3 and st.known == st.length - 3 and st.sampler.num_iter == 3
    programs = st.engine.sample._cache_size()  # the sampler is shared in the process: count what this stream adds
    x = audio[: 16000 * 4]
    n = int(len(x) / 16000 * 30)
    got, out_at = [], {}
    for f in range(1, n + 1):  # push until the audio covers f frames (and one sample of the next)
        st.push(x[st.pushed: min(len(x), int(np.ceil(f * 16000 / 30)) + 1)])
        frames = st.pull()
        got.append(frames)
        out_at.update({int(i): f for i in frames.index})
    st.finish()
    got.append(st.pull())
    frames = Frames.concat(got)
    np.testing.assert_array_equal(frames.index, np.arange(n))
    for i in range(n - 3 - look):  # the end of the stream hands out the rest at finish
        ready = 3 * ((i + look) // 3) + 3  # the end of the hop of the last token its decode reads
        assert out_at[i] <= ready + 1, (i, out_at[i], ready)  # that audio and one frame more (it goes on)
        assert st.algorithmic_latency(i) == pytest.approx((ready - i) / 30)
    assert out_at[0] == 3 * (look // 3) + 4
    assert st.engine.sample._cache_size() - programs <= 1
    assert np.all(np.isfinite(frames.poses)) and frames.poses.std(0).max() > 1e-2  # it moves


def test_stream_cli_hop(stage2, audio, tmp_path, capsys):
    """``magjax stream --hop``: the summary names the hop; a hop past the window's, or a short hop on the offline
    grid, is one line and exit 2 with nothing written."""
    from magjax.readers.beat2 import load_motion

    wav = tmp_path / "short.wav"
    soundfile.write(wav, audio[: 16000 * 3], 16000)
    assert _cli(stage2, "--audio", str(wav), "--hop", "0.1", "--right-context", "0", "--out", str(tmp_path / "h.npz")) == 0
    assert "hop 0.1 s" in capsys.readouterr().out and load_motion(tmp_path / "h.npz").num_frames == 90
    for args, said in ((["--hop", "5"], "the hop must be from 1/30 s"),
                       (["--hop", "0.1", "--right-context", "offline"], "needs live feature chunks")):
        assert _cli(stage2, "--audio", str(wav), *args, "--out", str(tmp_path / "bad.npz")) == 2
        err = capsys.readouterr().err
        assert said in err and err.strip().count("\n") == 0 and not (tmp_path / "bad.npz").exists()
    with pytest.raises(SystemExit) as exc:  # argparse's own: usage, then the line
        _cli(stage2, "--audio", str(wav), "--hop", "-1", "--out", str(tmp_path / "bad.npz"))
    assert exc.value.code == 2 and "expected seconds > 0 or 'window'" in capsys.readouterr().err


def test_bad_samples_stop_the_stream_and_keep_the_frames(gen, audio):
    from magjax.generation.stream import GestureStream

    st = GestureStream(gen, speaker=1, sampler=FAST, seed=7, live=WINDOW_HOP)
    st.push(audio[: 16000 * 5])
    kept = st.pull()
    bad = audio[16000 * 5: 16000 * 6].copy()
    bad[100] = np.nan
    with pytest.raises(DataError, match=r"non-finite sample \(NaN or inf\) 100 samples into the block after 5.000 s"):
        st.push(bad)
    assert len(kept) > 0 and np.all(np.isfinite(kept.poses))
    with pytest.raises(DataError, match="before one motion frame"):
        GestureStream(gen, speaker=1, sampler=FAST, live=None).finish()


def _pcm(x):
    return (np.clip(x, -1, 1) * 32767).astype("<i2").tobytes()


class _Stdin:
    def __init__(self, data: bytes):
        import io

        self.buffer = io.BytesIO(data)


def _cli(stage2, *args):
    from magjax.cli import main

    return main(["stream", "--checkpoint", str(stage2 / "mmag"), "--num-iter", "3", "--steps", "5", "--seed", "7", *args])


def test_stream_cli_reads_pcm_from_stdin_and_writes_jsonl(stage2, audio, tmp_path, monkeypatch, capsys):
    from magjax.readers.beat2 import load_motion

    monkeypatch.setattr("sys.stdin", _Stdin(_pcm(audio)))
    out, lines = tmp_path / "live.npz", tmp_path / "live.jsonl"
    assert _cli(stage2, "--audio", "-", "--right-context", "0.25", "--out", str(out), "--jsonl", str(lines)) == 0
    n = int(len(audio) / 16000 * 30)
    motion = load_motion(out)
    rows = [__import__("json").loads(line) for line in lines.read_text().splitlines()]
    assert motion.num_frames == n and [r["frame"] for r in rows] == list(range(n))
    np.testing.assert_allclose(np.asarray([r["poses"] for r in rows]), motion.poses, atol=1e-5)
    said = capsys.readouterr().out
    assert f"{n} frames" in said and "latency p50" in said and "right context 0.25 s" in said


def test_stream_cli_realtime_file_keeps_up(stage2, audio, tmp_path, capsys):
    wav = tmp_path / "short.wav"
    soundfile.write(wav, audio[: 16000 * 3], 16000)
    assert _cli(stage2, "--audio", str(wav), "--realtime", "--out", str(tmp_path / "rt.npz")) == 0
    said = capsys.readouterr().out
    assert "kept up: yes" in said and "90 frames" in said


def test_stream_cli_bad_stdin_says_what_and_keeps_the_frames(stage2, audio, tmp_path, monkeypatch, capsys):
    import io

    from magjax.readers.beat2 import load_motion

    wav = io.BytesIO()
    soundfile.write(wav, audio[:16000], 16000, format="WAV")
    monkeypatch.setattr("sys.stdin", _Stdin(wav.getvalue()))
    assert _cli(stage2, "--audio", "-", "--out", str(tmp_path / "a.npz")) == 2
    assert "audio file header, not raw PCM" in capsys.readouterr().err and not (tmp_path / "a.npz").exists()

    monkeypatch.setattr("sys.stdin", _Stdin(_pcm(audio) + b"\x01"))  # one byte too many: cut mid-sample
    assert _cli(stage2, "--audio", "-", "--right-context", "0.25", "--out", str(tmp_path / "b.npz")) == 2
    err = capsys.readouterr().err
    assert "ended mid-sample" in err and err.count("\n") == 1
    kept = load_motion(tmp_path / "b.npz")
    assert 0 < kept.num_frames < int(len(audio) / 16000 * 30) and np.all(np.isfinite(kept.poses))


def test_other_rates_go_through_the_streaming_resampler(gen, audio):
    """44.1 kHz pushed in odd blocks comes out as the 16 kHz audio's frames (the resampler's tail flushed
    at finish: not one frame short)."""
    import librosa
    import soxr

    from magjax.generation.stream import Frames, GestureStream

    x = audio[: 16000 * 4]
    up = librosa.resample(x, orig_sr=16000, target_sr=44100)
    st = GestureStream(gen, speaker=1, sampler=FAST, seed=7, live=WINDOW_HOP, sample_rate=44100)
    got = []
    for i in range(0, len(up), 3001):
        st.push(up[i: i + 3001])
        got.append(st.pull())
    st.finish()
    frames = Frames.concat(got + [st.pull()])
    # the same 44.1 kHz audio resampled at once by soxr (the same HQ filter) and streamed at 16 kHz
    ref, _ = _stream(gen, soxr.resample(up, 44100, 16000, quality="HQ").astype(np.float32), 3001, live=WINDOW_HOP)
    assert len(frames) == len(ref) == 120
    np.testing.assert_allclose(frames.poses, ref.poses, rtol=0, atol=1e-4)
    np.testing.assert_allclose(frames.trans, ref.trans, rtol=0, atol=1e-4)


def test_an_upload_and_two_live_streams_at_once_give_what_each_gives_alone(stage2, audio):
    """``magjax serve``'s threads: an upload's generation traced on XLA's products (``rows_dense.disabled()``,
    as a benchmark would) and two live streams on the chain kernel, all three tracing their programs at once on
    fresh generators: each gives exactly what it gives alone. The chain kernel's choice is per thread and part
    of each sampler's key, so one thread's choice never leaks into another's program."""
    import concurrent.futures

    from magjax.generation.generator import Generator
    from magjax.generation.stream import GestureStream
    from magjax.kernels import rows_dense

    x = audio[: 16000 * 3]

    def upload(g):
        with rows_dense.disabled():
            return g.generate(x, speaker=1, seed=7, sampler=FAST).poses

    def run_live(g, seed):
        from magjax.generation.stream import Frames

        st = GestureStream(g, speaker=1, sampler=FAST, seed=seed, live=WINDOW_HOP)
        got = []
        for i in range(0, len(x), 1600):
            st.push(x[i: i + 1600])
            got.append(st.pull())
        st.finish()
        got.append(st.pull())
        return Frames.concat(got).poses

    alone = [upload(Generator.load(str(stage2 / "mmag"))), run_live(Generator.load(str(stage2 / "mmag")), 3),
             run_live(Generator.load(str(stage2 / "mmag")), 4)]
    gens = [Generator.load(str(stage2 / "mmag")) for _ in range(3)]  # nothing compiled yet: all three trace at once
    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        futures = [pool.submit(upload, gens[0]), pool.submit(run_live, gens[1], 3), pool.submit(run_live, gens[2], 4)]
        together = [f.result() for f in futures]
    for a, b in zip(alone, together, strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.abs(alone[1] - alone[2]).max() > 1e-3  # two seeds: two motions


@pytest.mark.slow
def test_a_long_live_stream_runs_in_bounded_memory(gen, audio):
    """Six minutes pushed faster than real time in 100-ms blocks: after the first minute the stream's Python and
    numpy memory stays flat (tracemalloc; every frame handed out as it comes, none kept: four minutes of tokens
    alone would be 1.4 MB), and what it holds of the past is bounded: the tokens the decoders still read and the
    stamps of pushes still to answer."""
    import tracemalloc

    from magjax.generation.stream import GestureStream

    st = GestureStream(gen, speaker=1, sampler=FAST, seed=0, live=WINDOW_HOP)
    block = np.resize(audio, 16000 * 60)  # a minute of speech, looped
    tracemalloc.start()
    try:
        marks, frames = {}, 0
        for minute in range(6):
            for i in range(0, len(block), 1600):
                st.push(block[i: i + 1600])
                frames += len(st.pull())
            if minute in (1, 5):
                marks[minute] = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert frames >= 6 * 60 * 30 - 60  # handed out as it went (up to the decoders' look-ahead and a hop)
    assert marks[5] - marks[1] < 0.75 * 2**20, marks
    assert len(st.row._tokens) <= 4 * st.length and len(st.push_times) <= 1100
