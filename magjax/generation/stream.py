"""Live gestures: a stage-2 run driven by an audio stream, producing each frame as soon as it is final.

``GestureStream(gen, speaker=...)`` takes 16 kHz mono float blocks of any size (``push``), and hands back the
frames that became final since the last call (``pull``); ``finish`` ends the stream (the last, partial
window). The path per window is the offline one (``Generator.iter_many``): features of a chunk of frames
from its audio plus context either side, the jitted window sampler with the previous window's last frames
as its seed and the key ``fold_in(key(seed), w)``, then the frozen decoders and the pose conversion.

When is a frame final? Window w covers frames ``w * hop .. w * hop + L - 1`` (hop = L - seed frames). It is
generated once the features of all its frames are final, i.e. once the audio reaches its last frame plus the
feature extractors' right context; its frames are decoded once the next ``decode_context`` tokens exist
(the decoders' receptive field), so a frame's algorithmic latency is at most ``hop + right context +
decode context`` frames, plus compute.

``right_context=None`` computes features on the offline grid (``Generator.CHUNK_FRAMES`` frames per chunk,
``CONTEXT_FRAMES`` either side): the streamed motion then equals ``Generator.generate`` on the same audio
at the same seed, at the price of a chunk's worth of latency (a minute). A number of seconds switches to
live chunks, one per window (its new frames), with that much audio after them: features then differ near
chunk edges, by an amount BENCHMARKS.md measures ("Live gestures").
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import soxr

from magjax.conventions import FPS, SAMPLE_RATE
from magjax.data.audio import AudioStream
from magjax.data.beat2 import Motion, save_motion
from magjax.data.speakers import SpeakerSet
from magjax.errors import DataError
from magjax.features.text import word_ids_per_frame
from magjax.generation.generator import Generator, _window_count, parts_to_poses, window_features
from magjax.generation.sampling import SamplerConfig

SPF = SAMPLE_RATE / FPS  # samples per motion frame


@dataclasses.dataclass(frozen=True)
class Frames:
    """Final frames: ``index`` [n] (frame numbers from 0), ``poses`` [n, 165] axis-angle, ``trans`` [n, 3],
    ``latency_s`` [n] (from the push that completed the frame's audio to the pull that returned it)."""

    index: np.ndarray
    poses: np.ndarray
    trans: np.ndarray
    latency_s: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @staticmethod
    def concat(parts: list["Frames"]) -> "Frames":
        if not parts:
            return Frames(np.zeros(0, np.int64), np.zeros((0, 165), np.float32), np.zeros((0, 3), np.float32), np.zeros(0))
        return Frames(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Frames)))


def decoder_context(gen: Generator) -> int:
    """Tokens either side that a decoded frame depends on: one per kernel-3 convolution of a part decoder
    (``TCNDecoder``: the input projection, two residual blocks of two, one per layer, the output)."""
    cfg = gen.task.vae.cfg.vae
    return int(cfg.code_dim != cfg.width) + 4 + cfg.layers + 1


class GestureStream:
    """One speaker's live stream over a loaded ``Generator``.

    Args:
      gen: the stage-2 run (``Generator.load``).
      speaker: speaker index (``SpeakerSet.resolve`` gives it from a name).
      sampler: sampler settings (as ``magjax generate``).
      seed: sampling seed (the offline ``--seed``).
      right_context: seconds of audio after a chunk that its features wait for; None: the offline grid
        (equal to ``generate``).
      seed_tokens: [seed_frames, C] tokens of the motion to continue from (default: the rest pose).
      words: word intervals known in advance (a TextGrid of a prepared script), or None.
      sample_rate: the rate of the pushed samples; other than 16 kHz they go through soxr's streaming
        resampler (the one ``AudioStream`` uses for files).
      clock: the time source of the latencies (``time.perf_counter``).
    """

    def __init__(self, gen: Generator, *, speaker: int, sampler: SamplerConfig = SamplerConfig(), seed: int = 0,
                 right_context: float | None = None, seed_tokens: np.ndarray | None = None, words=None,
                 sample_rate: int = SAMPLE_RATE, clock=time.perf_counter):
        task = gen.task
        self.resampler = None
        if sample_rate != SAMPLE_RATE:
            self.resampler = soxr.ResampleStream(sample_rate, SAMPLE_RATE, 1, dtype="float32", quality="HQ")
        if task.vae.cfg.vae.stride != 1:
            raise ValueError("streaming needs one latent token per frame (stage 1 with stride 1)")
        self.gen, self.speaker, self.words, self.clock = gen, int(speaker), words, clock
        self.L, self.n_seed = task.cfg.length, task.tcfg.seed_frames
        self.hop = self.L - self.n_seed
        self.offline = right_context is None
        if not self.offline and right_context < 0:
            raise ValueError(f"right_context must be >= 0 seconds, got {right_context}")
        self.left = gen.CONTEXT_FRAMES
        self.right = gen.CONTEXT_FRAMES if self.offline else int(round(right_context * FPS))
        self.dctx = decoder_context(gen)
        self.sample = gen.window_sampler(sampler)
        self.keys = jnp.stack([jax.random.key(seed)])
        self.seeds = np.zeros((self.L, task.cfg.token_dim), np.float32)
        self.seeds[: self.n_seed] = gen.rest_tokens(self.L)[: self.n_seed] if seed_tokens is None else \
            np.asarray(seed_tokens, np.float32).reshape(self.n_seed, -1)
        # audio: samples buf_start.. held; `pushed` in all; push times to date each frame's audio
        self.buf, self.buf_start, self.pushed = np.zeros(0, np.float32), 0, 0
        self.pending: list[np.ndarray] = []  # pushed blocks not yet joined to buf
        self.push_ends: list[int] = []
        self.push_times: list[float] = []
        # features of frames feat_start..feat_end-1 held; chunks done in order
        self.feats: dict | None = None
        self.feat_start, self.feat_end, self.chunk_index = 0, 0, 0
        self.tokens = np.zeros((0, task.cfg.token_dim), np.float32)  # every frame's token so far
        self.window_index = 0
        self.final_end = 0  # frames decoded and handed out
        self.finished = False
        self.decode_len = self.L + self.hop + 2 * self.dctx  # every decode call is padded to this: one program

    def warm_up(self) -> None:
        """Compile what the stream will run (feature shapes of its chunks, the window sampler, the decoder)
        on a throwaway stream of quiet noise, so that the first real window does not wait for XLA."""
        other = GestureStream(self.gen, speaker=self.speaker, right_context=None if self.offline else self.right / FPS)
        other.sample = self.sample
        frames = self.L + 3 * self.hop + self.right + 1
        noise = np.random.default_rng(0).normal(scale=1e-3, size=int(frames * SPF)).astype(np.float32)
        other.push(noise)
        other.pull()
        other.finish()
        other.pull()

    # ------------------------------------------------------------------ audio in
    def push(self, samples, at: float | None = None) -> None:
        """Append 16 kHz mono float samples (any block size) and generate every window that became ready.
        ``at``: when the block's last sample was spoken (its frames' latencies count from then; default
        now, the time of the push)."""
        if self.finished:
            raise DataError("push after finish(): start a new GestureStream")
        x = np.asarray(samples, np.float32).reshape(-1)
        if not np.all(np.isfinite(x)):
            bad = int(np.flatnonzero(~np.isfinite(x))[0])
            raise DataError(f"the audio stream has a non-finite sample (NaN or inf) {bad} samples into the block "
                            f"after {self.pushed / SAMPLE_RATE:.3f} s; the frames before it are kept")
        if self.resampler is not None:
            x = self.resampler.resample_chunk(x)
        if not len(x):
            return
        self.pending.append(x)
        self.pushed += len(x)
        self.push_ends.append(self.pushed)
        self.push_times.append(self.clock() if at is None else at)
        if self.n_frames > self._chunk(self.chunk_index)[1] + self.right:  # a chunk's audio is complete
            self._advance(final=False)

    def finish(self) -> None:
        """End the stream: the features and windows of the audio's last frames (a partial last window)."""
        if self.finished:
            return
        if self.resampler is not None:  # the resampler's tail
            tail = self.resampler.resample_chunk(np.zeros(0, np.float32), last=True)
            self.resampler = None
            self.push(tail)
        self.finished = True
        if int(self.pushed / SAMPLE_RATE * FPS) < 1:
            raise DataError("the audio stream ended before one motion frame (1/30 s) of audio")
        self._advance(final=True)

    @property
    def n_frames(self) -> int:
        """Frames the audio pushed so far covers: ``floor(seconds * 30)``."""
        return int(self.pushed / SAMPLE_RATE * FPS)

    # ------------------------------------------------------------------ frames out
    def pull(self) -> Frames:
        """The frames that became final since the last call (possibly none)."""
        n = self.n_frames if self.finished else len(self.tokens) - self.dctx
        n = min(n, len(self.tokens))
        out = []
        while self.final_end < n:
            a = max(0, self.final_end - self.dctx)
            e = min(n, self.final_end + self.decode_len - 2 * self.dctx)  # frames final in this call
            b = min(len(self.tokens), e + self.dctx)
            parts = self.gen._decode_padded(self.tokens[a:b], self.decode_len)
            poses, trans = parts_to_poses({k: v[self.final_end - a: e - a] for k, v in parts.items()})
            index = np.arange(self.final_end, e)
            now = self.clock()
            out.append(Frames(index, poses, trans, np.asarray([now - self._audio_time(f) for f in index])))
            self.final_end = e
        return Frames.concat(out)

    def algorithmic_latency(self, frame: int) -> float:
        """Seconds from frame ``frame``'s audio to the audio the stream needs before the frame is final
        (no compute counted): its decode context's window, that window's feature chunk, the right context."""
        need = frame + self.dctx  # the last token the frame's decode reads
        w = 0 if need < self.L else -(-(need - self.L + 1) // self.hop)  # the window that generates it
        end = w * self.hop + self.L  # that window's last frame + 1
        k = 0
        while self._chunk(k)[1] < end:
            k += 1
        return (self._chunk(k)[1] + self.right + 1 - (frame + 1)) / FPS

    def _audio_time(self, frame: int) -> float:
        """When the push that completed frame ``frame``'s audio happened."""
        need = min(self.pushed, int(np.ceil((frame + 1) * SPF)))
        i = int(np.searchsorted(self.push_ends, need))
        return self.push_times[min(i, len(self.push_times) - 1)]

    # ------------------------------------------------------------------ the work
    def _chunk(self, k: int) -> tuple[int, int]:
        """Frames [f0, f1) of feature chunk k: the offline grid, or one chunk per window's new frames."""
        if self.offline:
            c = self.gen.CHUNK_FRAMES
            return k * c, (k + 1) * c
        return (0, self.L) if k == 0 else (self.L + (k - 1) * self.hop, self.L + k * self.hop)

    def _features(self, final: bool) -> None:
        """Compute every chunk whose audio (with its right context) has arrived; at the end, the rest."""
        n = self.n_frames
        if self.pending:
            self.buf = np.concatenate([self.buf, *self.pending])
            self.pending = []
        while True:
            f0, f1 = self._chunk(self.chunk_index)
            if f0 >= n:
                return
            if final:
                f1 = min(f1, n)
                b_frame = min(n, f1 + self.right)
                b = self.pushed if b_frame == n else int(round(b_frame * SPF))
            else:
                b_frame = f1 + self.right
                if n <= b_frame:  # not yet known to end after the context (the offline rule for the last chunk)
                    return
                b = int(round(b_frame * SPF))
            a_frame = max(0, f0 - self.left)
            a = int(round(a_frame * SPF))
            seg = self.buf[a - self.buf_start: b - self.buf_start]
            out = self.gen.chunk_features(seg, a_frame, b_frame, f0, f1)
            if self.gen.vocab is not None:
                out["word_ids"] = word_ids_per_frame(self.words, f1, self.gen.vocab)[f0:f1]
            self.feats = out if self.feats is None else {k: np.concatenate([self.feats[k], v]) for k, v in out.items()}
            self.feat_end = f1
            self.chunk_index += 1
            nxt0 = self._chunk(self.chunk_index)[0]
            drop = int(round(max(0, nxt0 - self.left) * SPF)) - self.buf_start  # the next chunk's audio starts here
            if drop > 0:
                self.buf, self.buf_start = self.buf[drop:], self.buf_start + drop

    def _advance(self, final: bool) -> None:
        self._features(final)
        n = self.n_frames
        total = _window_count(n, self.L, self.n_seed) if final else None
        while True:
            w = self.window_index
            s = w * self.hop
            if final and w >= total:
                return
            if not final and s + self.L > self.feat_end:
                return
            window = window_features(self.feats, s - self.feat_start, self.L)
            low, hubert, word_ids = self.gen.task.audio_text(window)
            wkeys = jax.vmap(jax.random.fold_in, in_axes=(0, None))(self.keys, w)
            tokens = np.asarray(self.sample(self.gen.params, low, hubert, word_ids, jnp.asarray([self.speaker], jnp.int32),
                                            jnp.asarray(self.seeds[None]), wkeys))[0]
            new = tokens if w == 0 else tokens[self.n_seed:]
            self.tokens = np.concatenate([self.tokens, new])[: n if final else None]
            self.seeds = np.zeros_like(self.seeds)
            self.seeds[: self.n_seed] = tokens[-self.n_seed:]
            self.window_index += 1
            nxt = self.window_index * self.hop  # features before the next window's start are no longer needed
            if nxt > self.feat_start:
                self.feats = {k: v[nxt - self.feat_start:] for k, v in self.feats.items()}
                self.feat_start = nxt


# ---------------------------------------------------------------------------------------- sources and the loop
CONTAINER_MAGIC = (b"RIFF", b"RIFX", b"fLaC", b"OggS", b"ID3", b"\xff\xfb", b"FORM")


def pcm_blocks(fh, rate: int = SAMPLE_RATE, block_samples: int = 320):
    """16 kHz float32 blocks from raw 16-bit little-endian mono PCM at ``rate`` read from the binary file
    ``fh`` (``sys.stdin.buffer``: what ``ffmpeg -f s16le -ac 1 -ar 16000 -`` or ``arecord -f S16_LE -c 1``
    write). Other rates go through soxr's streaming resampler (as ``AudioStream``). A container header
    (WAV, FLAC, Ogg, MP3) or a stream that ends mid-sample is a ``DataError``."""
    resampler = soxr.ResampleStream(rate, SAMPLE_RATE, 1, dtype="float32", quality="HQ") if rate != SAMPLE_RATE else None
    carry, first = b"", True
    while True:
        data = fh.read(2 * block_samples)
        if first and data and any(data.startswith(m) for m in CONTAINER_MAGIC):
            raise DataError("stdin starts with an audio file header, not raw PCM; pipe 16-bit mono PCM, e.g. "
                            "ffmpeg -i IN -f s16le -ac 1 -ar 16000 - | magjax stream --audio - ...")
        first = False
        if not data:
            break
        data = carry + data
        whole = len(data) // 2 * 2
        carry = data[whole:]
        x = np.frombuffer(data[:whole], "<i2").astype(np.float32) / 32768.0
        out = resampler.resample_chunk(x) if resampler is not None else x
        if len(out):
            yield out
    if resampler is not None:
        tail = resampler.resample_chunk(np.zeros(0, np.float32), last=True)
        if len(tail):
            yield tail
    if carry:
        raise DataError("the PCM stream ended mid-sample (an odd number of bytes); the frames before it are kept")


@dataclasses.dataclass(frozen=True)
class StreamReport:
    """What ``run_stream`` measured: frames out, seconds of audio in, the frame latencies (p50 / p95 / max,
    seconds), the algorithmic part (window hop + right context + decode context, without compute; mean
    and max over the frames), whether compute kept pace with paced audio (``realtime``: it never fell more
    than one window hop behind, ``max_lag_s``), and the error that ended the stream, if any."""

    frames: int
    audio_seconds: float
    latency_p50: float
    latency_p95: float
    latency_max: float
    algorithmic_mean: float
    algorithmic_max: float
    realtime: bool
    max_lag_s: float
    kept_up: bool
    error: str | None = None


def run_stream(stream: GestureStream, blocks, *, realtime: bool = False, pace: bool = True, on_frames=None,
               sleep=time.sleep):
    """Push ``blocks`` (16 kHz float arrays) into ``stream`` and pull after each. ``realtime``: the audio is
    speech happening now; block k was spoken at ``t0 + (its last sample) / 16 kHz`` (t0: the first block),
    frame latencies count from then (so a backlog of unread audio counts too), and ``pace`` (a file) pushes
    no block before that time (a live pipe is paced by its writer: ``pace=False``). ``on_frames(Frames)``
    sees each pull's frames as they come. A ``DataError`` from the source or the samples ends the stream:
    the frames already produced are returned with the error in the report. Returns (Frames, StreamReport)."""
    clock = stream.clock
    t0, pushed, lag, parts, error = None, 0, 0.0, [], None

    def take(f: Frames):
        if len(f):
            parts.append(f)
            if on_frames is not None:
                on_frames(f)

    try:
        for x in blocks:
            at = None
            if realtime:
                t0 = clock() if t0 is None else t0
                spoken = t0 + (pushed + len(x)) / SAMPLE_RATE
                if pace and spoken > clock():
                    sleep(spoken - clock())
                at = min(clock(), spoken)
            stream.push(x, at=at)
            pushed += len(x)
            take(stream.pull())
            if realtime:
                lag = max(lag, clock() - (t0 + pushed / SAMPLE_RATE))
        stream.finish()
        take(stream.pull())
    except DataError as exc:
        error = str(exc)
    frames = Frames.concat(parts)
    lat = frames.latency_s if len(frames) else np.zeros(1)
    algo = np.asarray([stream.algorithmic_latency(int(f)) for f in frames.index]) if len(frames) else np.zeros(1)
    hop_s = stream.hop / FPS
    report = StreamReport(len(frames), pushed / SAMPLE_RATE, float(np.percentile(lat, 50)), float(np.percentile(lat, 95)),
                          float(lat.max()), float(algo.mean()), float(algo.max()), realtime, float(lag),
                          bool(realtime and lag <= hop_s), error)
    return frames, report


def stream_to_file(checkpoint: str, audio: str, out: str, *, speaker: str | None = None,
                   sampler: SamplerConfig = SamplerConfig(), seed: int = 0, right_context: float | None = 0.25,
                   realtime: bool = False, rate: int = SAMPLE_RATE, block_ms: float = 20.0, jsonl: str | None = None,
                   hubert_model: str | None = None, stdin=None) -> StreamReport:
    """``magjax stream``'s job: stream ``audio`` (a file, or ``-``: raw 16-bit PCM at ``rate`` from ``stdin``)
    through the stage-2 run in ``checkpoint``; every final frame goes to ``jsonl`` as it comes (``-``:
    stdout) and all of them to the BEAT2 npz ``out`` at the end, also when a bad stream stops it early."""
    if not out.endswith(".npz"):
        raise DataError(f"--out {out}: give a .npz path (BEAT2 keys)")
    block = max(1, int(round(block_ms * SAMPLE_RATE / 1000)))
    if audio == "-":
        blocks = pcm_blocks(stdin if stdin is not None else sys.stdin.buffer, rate, block)
    else:
        src = AudioStream(audio, block_seconds=block_ms / 1000)
        blocks = src.blocks()
    gen = Generator.load(checkpoint, hubert_model=hubert_model)
    speakers = SpeakerSet.from_json(gen.cache_manifest["speakers"])
    who = speakers.lookup(speaker if speaker is not None else speakers.speakers[0].id)
    st = GestureStream(gen, speaker=who.index, sampler=sampler, seed=seed, right_context=right_context)
    st.warm_up()
    sink = None if jsonl is None else (sys.stdout if jsonl == "-" else open(jsonl, "w"))

    def write(f: Frames):
        if sink is None:
            return
        for i, p, t in zip(f.index, f.poses, f.trans):
            sink.write(json.dumps({"frame": int(i), "time": round(int(i) / FPS, 4), "poses": np.round(p, 6).tolist(),
                                   "trans": np.round(t, 6).tolist()}) + "\n")
        sink.flush()

    try:
        frames, report = run_stream(st, blocks, realtime=realtime, pace=audio != "-", on_frames=write)
    finally:
        if sink is not None and sink is not sys.stdout:
            sink.close()
    if len(frames):
        n = len(frames)
        save_motion(out, Motion(frames.poses, frames.trans, np.zeros(300, np.float32), np.zeros((n, 100), np.float32), FPS))
    return report


def generate_streamed(gen: Generator, requests, sampler: SamplerConfig = SamplerConfig(), *,
                      right_context: float | None = 0.25, block_seconds: float = 0.02) -> list:
    """Offline ``Request``s (array audio) through ``GestureStream``, one at a time: the motion a live
    consumer would have received (``evaluate(..., generate=...)`` scores it). ``n_frames`` is honoured by
    streaming only the audio of those frames."""
    out = []
    block = max(1, int(block_seconds * SAMPLE_RATE))
    for req in requests:
        audio = np.concatenate([np.asarray(b, np.float32) for b in req.blocks])
        if req.n_frames is not None:
            audio = audio[: int(req.n_frames * SPF) + 1]
        st = GestureStream(gen, speaker=req.speaker, sampler=sampler, seed=req.seed, right_context=right_context,
                           seed_tokens=req.seed_tokens, words=req.words)
        frames, report = run_stream(st, (audio[i: i + block] for i in range(0, len(audio), block)))
        if report.error:
            raise DataError(report.error)
        n = len(frames)
        out.append(Motion(frames.poses, frames.trans, np.zeros(300, np.float32), np.zeros((n, 100), np.float32), FPS))
    return out
