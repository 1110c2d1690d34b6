"""Live gestures: a stage-2 run driven by an audio stream, producing each frame as soon as it is final.

``GestureStream(gen, speaker=...)`` takes 16 kHz mono float blocks of any size (``push``), and hands back the
frames that became final since the last call (``pull``); ``finish`` ends the stream (the last, partial
window). The stream is one ``Row`` of the window engine (``magjax.generation.engine``) that offline generation
runs too: features of a chunk of frames from its audio plus context either side, the jitted window sampler
with the previous window's last frames as its seed and the key ``fold_in(key(seed), w)``, then the frozen
decoders (``Generator.decode_frames``) and the pose conversion. Only the feature grid is the stream's choice.

When is a frame final? Window w covers frames ``w * hop .. w * hop + L - 1`` (by default hop = L - seed
frames: each window samples all but its 4 seed tokens). It is generated once the features of all its frames
are final, i.e. once the audio reaches its last frame plus the feature extractors' right context; its frames
are decoded once the next ``MotionCodec.lookahead`` tokens exist (the decoders' receptive field after a frame:
none for a causal decoder), so a frame's algorithmic latency is at most ``hop + right context + look-ahead``
frames, plus compute.

A shorter hop (``LiveConfig.hop``, seconds; the default 0.5 s) gives short hops: every window knows all but its
last ``hop`` frames (the window before it generated them) and samples those, so a frame waits for at most one hop
of audio. The stream then starts on ``L - hop`` frames of silence in the seed pose before the audio (not output),
so the first window too samples just one hop: the first frame is out a hop after its audio.

``live=None`` computes features on the offline grid (``Generator.CHUNK_FRAMES`` frames per chunk,
``CONTEXT_FRAMES`` either side) at the window hop: the streamed motion then equals ``Generator.generate`` on the
same audio at the same seed, at the price of a chunk's worth of latency (a minute). A ``LiveConfig`` (the default
``LIVE``) runs live chunks, one per window (its new frames), with ``right_context`` seconds of audio after them:
features then differ near chunk edges, by an amount BENCHMARKS.md measures ("Live gestures").
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time

import numpy as np
import soxr

from magjax.core.conventions import FPS, SAMPLE_RATE, SAMPLES_PER_FRAME
from magjax.core.errors import DataError, InputError
from magjax.core.live import LIVE, LiveConfig
from magjax.core.parts import EXPRESSION_DIM, holder
from magjax.generation.engine import FeatureGrid, frames_of
from magjax.generation.generator import Generator, parts_to_poses
from magjax.generation.sampling import SamplerConfig
from magjax.readers.audio import AudioStream, first_non_finite
from magjax.readers.beat2 import Motion, save_motion


@dataclasses.dataclass(frozen=True)
class Frames:
    """Final frames: ``index`` [n] (frame numbers from 0), ``poses`` [n, 165] axis-angle, ``trans`` [n, 3],
    ``latency_s`` [n] (from the push that completed the frame's audio to the pull that returned it),
    ``expressions`` [n, 100] (the face's coefficients; zero unless the model has a part holding them)."""

    index: np.ndarray
    poses: np.ndarray
    trans: np.ndarray
    latency_s: np.ndarray
    expressions: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    @staticmethod
    def concat(parts: list[Frames]) -> Frames:
        """The frames of ``parts`` one after another (an empty ``Frames`` for none)."""
        if not parts:
            return Frames(np.zeros(0, np.int64), np.zeros((0, 165), np.float32), np.zeros((0, 3), np.float32), np.zeros(0),
                          np.zeros((0, EXPRESSION_DIM), np.float32))
        return Frames(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Frames)))


class GestureStream:
    """One speaker's live stream over a loaded ``Generator``: one ``Row`` of the window engine that the pushed
    audio feeds, advanced whenever its next window is ready.

    Args:
      gen: the stage-2 run (``Generator.load``).
      speaker: speaker index (``GestureModel.speakers.lookup(name).index``).
      sampler: sampler settings (as ``magjax generate``).
      seed: sampling seed (the offline ``--seed``).
      live: the stream's timing (``LiveConfig``: right context, hop, HuBERT context; default ``LIVE``, what
        ``magjax stream`` and ``magjax serve`` run). None: the offline feature grid and the window hop (equal to
        ``generate``). A hop shorter than the window hop samples each window's last hop in at most one round per
        frame (``sampler.num_iter`` capped at the hop's frames: more rounds would reveal nothing); the stream's
        HuBERT front-end runs once per sample (``magjax.features.live_hubert``) unless ``live.hubert_context`` is
        None (each chunk's own forward); HuBERT's context is unused on the offline grid and without a HuBERT branch.
      seed_tokens: [seed_frames, C] tokens of the motion to continue from (default: the rest pose).
      words: word intervals known in advance (a TextGrid of a prepared script), or None.
      sample_rate: the rate of the pushed samples; other than 16 kHz they go through soxr's streaming
        resampler (the one ``AudioStream`` uses for files).
      clock: the time source of the latencies (``time.perf_counter``).
    """

    def __init__(self, gen: Generator, *, speaker: int, sampler: SamplerConfig = SamplerConfig(), seed: int = 0,
                 live: LiveConfig | None = LIVE, seed_tokens: np.ndarray | None = None, words=None,
                 sample_rate: int = SAMPLE_RATE, clock=time.perf_counter):
        model = gen.model
        self.live = live
        right_context = None if live is None else live.right_context
        hop = None if live is None else live.hop
        hubert_context = LIVE.hubert_context if live is None else live.hubert_context
        self.resampler = None
        if sample_rate != SAMPLE_RATE:
            self.resampler = soxr.ResampleStream(sample_rate, SAMPLE_RATE, 1, dtype="float32", quality="HQ")
        if model.codec.stride != 1:
            raise ValueError("streaming needs one latent token per frame (stage 1 with stride 1)")
        self.length, self.n_seed = model.length, model.seed_frames
        longest = self.length - self.n_seed
        self.hop = longest if hop is None else int(round(hop * FPS))
        if not 1 <= self.hop <= longest:
            raise ValueError(f"the hop must be from 1/{FPS} s (one frame) to {longest / FPS:g} s (this run's window hop), "
                             f"got {hop:g} s")
        self.offline = right_context is None
        if self.hop < longest:  # each window samples its last hop; a cosine schedule over it needs no more rounds
            sampler = dataclasses.replace(sampler, num_iter=min(sampler.num_iter, self.hop))
        self.gen, self.sampler, self.clock = gen, sampler, clock
        self.known = self.length - self.hop  # tokens of a window given before it is sampled
        self.lead = 0 if self.hop == longest else self.known  # frames of silence in the seed pose before the audio
        self.lead_samples = int(round(self.lead * SAMPLES_PER_FRAME))
        self.grid = gen.offline_grid() if self.offline else \
            FeatureGrid.live(self.length, self.hop, gen.CONTEXT_FRAMES, int(round(right_context * FPS)))
        self.right = self.grid.right
        self.dctx, self.look = model.codec.context, model.codec.lookahead
        self.engine = gen.engine(sampler, self.known)
        if words is not None and self.lead:
            words = [dataclasses.replace(w, start=w.start + self.lead / FPS, end=w.end + self.lead / FPS) for w in words]
        self.hubert_context = hubert_context
        self.row = gen.row(self.grid, speaker=speaker, seed=seed, words=words, seed_tokens=seed_tokens, n_known=self.known,
                           hubert_context=hubert_context)
        self.row.features.push(np.zeros(self.lead_samples, np.float32))
        self.push_ends: list[int] = []  # samples pushed after each push, and when it happened
        self.push_times: list[float] = []
        self.final_end = self.lead  # the row's frames decoded and handed out (the lead is never handed out)
        self.finished = False
        # every decode call is padded to this + 2 x dctx: one program
        self.decode_chunk = self.length + self.hop if self.hop == longest else self.hop

    def warm_up(self) -> None:
        """Compile what the stream will run (feature shapes of its chunks, the window sampler, the decoder)
        on a throwaway stream of quiet noise, so that the first real window does not wait for XLA."""
        other = GestureStream(self.gen, speaker=self.row.speaker, sampler=self.sampler, live=self.live)
        frames = self.length + 3 * self.hop + self.right + 1
        noise = np.random.default_rng(0).normal(scale=1e-3, size=int(frames * SAMPLES_PER_FRAME)).astype(np.float32)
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
        bad = first_non_finite(x)
        if bad is not None:
            raise DataError(f"the audio stream has a non-finite sample (NaN or inf) {bad} samples into the block "
                            f"after {self.pushed / SAMPLE_RATE:.3f} s; the frames before it are kept")
        if self.resampler is not None:
            x = self.resampler.resample_chunk(x)
        if not len(x):
            return
        self.row.features.push(x)
        self.push_ends.append(self.pushed)
        self.push_times.append(self.clock() if at is None else at)
        self._advance()

    def finish(self) -> None:
        """End the stream: the features and windows of the audio's last frames (a partial last window)."""
        if self.finished:
            return
        if self.resampler is not None:  # the resampler's tail
            tail = self.resampler.resample_chunk(np.zeros(0, np.float32), last=True)
            self.resampler = None
            self.push(tail)
        self.finished = True
        if self.n_frames < 1:
            raise DataError("the audio stream ended before one motion frame (1/30 s) of audio")
        self.row.features.end(n_frames=self.lead + self.n_frames)
        self._advance()

    @property
    def pushed(self) -> int:
        """16 kHz samples pushed so far."""
        return self.row.features.pushed - self.lead_samples

    @property
    def n_frames(self) -> int:
        """Frames the audio pushed so far covers: ``floor(seconds * 30)``."""
        return frames_of(self.pushed)

    def _advance(self) -> None:
        while (window := self.row.window()) is not None:
            self.engine.advance([self.row], [window])
        if self.row.error is not None:
            raise self.row.error

    # ------------------------------------------------------------------ frames out
    def pull(self) -> Frames:
        """The frames that became final since the last call (possibly none)."""
        tokens, off, total = self.row.tokens, self.row.token_offset, self.row.n_tokens
        n = min(self.lead + self.n_frames if self.finished else total - self.look, total)
        if self.final_end >= n:
            return Frames.concat([])
        parts = self.gen.decode_frames(tokens, self.final_end - off, n - off, self.decode_chunk, self.dctx)
        poses, trans, expressions = parts_to_poses(parts, self.gen.model.codec.specs)
        index = np.arange(self.final_end, n) - self.lead
        now = self.clock()
        self.final_end = n
        out = Frames(index, poses, trans, np.asarray([now - self._audio_time(f) for f in index]), expressions)
        self._forget()
        return out

    def _forget(self) -> None:
        """Let go of what no later frame needs: tokens more than the decoders' reach behind the next frame out
        and the stamps of pushes before its audio (amortised: once a thousand are done with), so that an
        hours-long stream runs in bounded memory."""
        self.row.forget_before(self.final_end - self.dctx)
        need = min(self.pushed, -(-(self.final_end - self.lead + 1) * SAMPLE_RATE // FPS))
        done = int(np.searchsorted(self.push_ends, need))
        if done > 1000:
            del self.push_ends[:done], self.push_times[:done]

    def algorithmic_latency(self, frame: int) -> float:
        """Seconds from frame ``frame``'s audio to the audio the stream needs before the frame is final
        (no compute counted): its decoder look-ahead's window, that window's feature chunk, the right context."""
        frame += self.lead  # the row's frames
        need = frame + self.look  # the last token the frame's decode reads
        w = 0 if need < self.length else -(-(need - self.length + 1) // self.hop)  # the window that generates it
        end = w * self.hop + self.length  # that window's last frame + 1
        k = 0
        while self.grid.chunk(k)[1] < end:
            k += 1
        return (self.grid.chunk(k)[1] + self.right + 1 - (frame + 1)) / FPS

    def _audio_time(self, frame: int) -> float:
        """When the push that completed frame ``frame``'s audio happened."""
        # in integers: (f + 1) x 533.33 in floats can round past a whole sample
        need = min(self.pushed, -(-(frame + 1) * SAMPLE_RATE // FPS))
        i = int(np.searchsorted(self.push_ends, need))
        return self.push_times[min(i, len(self.push_times) - 1)]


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
    hop_seconds: float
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
    report = StreamReport(len(frames), pushed / SAMPLE_RATE, hop_s, float(np.percentile(lat, 50)), float(np.percentile(lat, 95)),
                          float(lat.max()), float(algo.mean()), float(algo.max()), realtime, float(lag),
                          bool(realtime and lag <= hop_s), error)
    return frames, report


def stream_to_file(checkpoint: str, audio: str, out: str, *, speaker: str | None = None,
                   sampler: SamplerConfig = SamplerConfig(), seed: int = 0, live: LiveConfig | None = LIVE,
                   realtime: bool = False, rate: int = SAMPLE_RATE, block_ms: float = 20.0, jsonl: str | None = None,
                   hubert_model: str | None = None, stdin=None) -> StreamReport:
    """``magjax stream``'s job: stream ``audio`` (a file, or ``-``: raw 16-bit PCM at ``rate`` from ``stdin``)
    through the stage-2 run in ``checkpoint`` at ``live``'s timing (``GestureStream``); every final frame goes to
    ``jsonl`` as it comes (``-``: stdout) and all of them to the BEAT2 npz ``out`` at the end, also when a bad stream
    stops it early."""
    if not out.endswith(".npz"):
        raise InputError(f"{{out}} {out}: give a .npz path (BEAT2 keys)", "out")
    block = max(1, int(round(block_ms * SAMPLE_RATE / 1000)))
    if audio == "-":
        blocks = pcm_blocks(stdin if stdin is not None else sys.stdin.buffer, rate, block)
    else:
        src = AudioStream(audio, block_seconds=block_ms / 1000)
        blocks = src.blocks()
    gen = Generator.load(checkpoint, hubert_model=hubert_model)
    speakers = gen.model.speakers
    who = speakers.lookup(speaker if speaker is not None else speakers.speakers[0].id)
    try:
        st = GestureStream(gen, speaker=who.index, sampler=sampler, seed=seed, live=live)
    except ValueError as exc:
        raise InputError(f"{{hop}}: {exc}", "hop") from None
    st.warm_up()
    files = contextlib.ExitStack()  # the JSON-lines file, closed whatever the stream ends with
    sink = None if jsonl is None else (sys.stdout if jsonl == "-" else files.enter_context(open(jsonl, "w")))  # noqa: SIM115 (ExitStack holds it)

    face = holder(gen.model.codec.specs, "expressions")

    def write(f: Frames):
        if sink is None:
            return
        for i, p, t, e in zip(f.index, f.poses, f.trans, f.expressions, strict=True):
            line = {"frame": int(i), "time": round(int(i) / FPS, 4), "poses": np.round(p, 6).tolist(), "trans": np.round(t, 6).tolist()}
            if face is not None:  # the coefficients the model generates
                line["expressions"] = np.round(e[: face.expressions], 6).tolist()
            sink.write(json.dumps(line) + "\n")
        sink.flush()

    with files:
        frames, report = run_stream(st, blocks, realtime=realtime, pace=audio != "-", on_frames=write)
    if len(frames):
        save_motion(out, Motion.from_poses(frames.poses, frames.trans, frames.expressions))
    return report


def generate_live(gen: Generator, requests, sampler: SamplerConfig = SamplerConfig(), *,
                  live: LiveConfig | None = LIVE, block_seconds: float = 0.02) -> list:
    """Offline ``Request``s (array audio) through ``GestureStream``, one at a time: the motion a live
    consumer would have received (``evaluate(..., generate=...)`` scores it). ``n_frames`` is honoured by
    streaming only the audio of those frames, ``seed_parts`` / ``seed_tokens`` by seeding the stream's first
    window; a request with a ``hint`` is refused (a live stream keeps no hint: ``Generator.generate_many``)."""
    out = []
    block = max(1, int(block_seconds * SAMPLE_RATE))
    for req in requests:
        if req.hint is not None:
            raise DataError("a live stream takes no hint (Request.hint): generate hinted requests offline "
                            "(Generator.generate_many)")
        audio = np.concatenate([np.asarray(b, np.float32) for b in req.blocks])
        if req.n_frames is not None:
            audio = audio[: int(req.n_frames * SAMPLES_PER_FRAME) + 1]
        st = GestureStream(gen, speaker=req.speaker, sampler=sampler, seed=req.seed, live=live,
                           seed_tokens=gen.seed_tokens(req.seed_tokens, req.seed_parts), words=req.words)
        frames, report = run_stream(st, (audio[i: i + block] for i in range(0, len(audio), block)))
        if report.error:
            raise DataError(report.error)
        out.append(Motion.from_poses(frames.poses, frames.trans, frames.expressions))
    return out
