"""``magjax generate``'s job: speech audio files (one, or a folder of them) -> BEAT2-format motion npz files.

``generate_files`` checks the inputs before the model loads (bad files fail fast), loads the stage-2 run
once, and yields one ``Generated`` per audio file. The files and their samples are generated in batches
(``Generator.iter_many``): a bad file gets its error in its ``Generated`` and the rest go on, and memory
is bounded by the batch, not the number of files. Outputs are written to a temporary name and renamed (``save_motion``): nothing is
half-written.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from collections.abc import Iterator

import numpy as np

from magjax.core.conventions import FPS
from magjax.core.errors import InputError, MagjaxError
from magjax.generation.engine import frames_of
from magjax.generation.generator import BATCH_SIZE, Generator, Request
from magjax.generation.hints import HintSpec, make_hint
from magjax.generation.sampling import SamplerConfig
from magjax.readers.audio import AudioStream
from magjax.readers.beat2 import load_motion, save_motion
from magjax.readers.speakers import Speaker
from magjax.readers.textgrid import check_coverage, read_word_intervals
from magjax.readers.transcript import spread_transcript

log = logging.getLogger(__name__)

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3", ".m4a")


@dataclasses.dataclass(frozen=True)
class Generated:
    """One audio file's result: the npz files written (one per sample), their frames, the audio's
    length, the speaker, the wall time; or ``error`` (a one-line message) when the file failed."""

    audio: str
    outputs: tuple[str, ...] = ()
    frames: int = 0
    audio_seconds: float = 0.0
    speaker: Speaker | None = None
    seconds: float = 0.0
    error: str | None = None


#: the largest transcript file read (an hour of speech is about 60 KB of words)
MAX_TRANSCRIPT_BYTES = 2**20


def read_transcript(text: str) -> str:
    """A transcript as given, or the contents of ``@FILE`` (UTF-8 text, at most ``MAX_TRANSCRIPT_BYTES``)."""
    if not text.startswith("@"):
        return text
    path = text[1:]
    if not os.path.isfile(path):
        raise MagjaxError(f"transcript file not found: {path}")
    size = os.path.getsize(path)
    if size > MAX_TRANSCRIPT_BYTES:
        raise MagjaxError(f"{path}: {size / 2**20:.1f} MB is not a transcript (an hour of speech is about 60 KB of words); "
                          "give the words of this recording")
    try:
        with open(path, "rb") as fh:
            return fh.read(MAX_TRANSCRIPT_BYTES + 1).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MagjaxError(f"{path}: not UTF-8 text (a byte at {exc.start} is not); save the transcript as UTF-8") from None


def check_audio(path: str, textgrid: str | None = None) -> AudioStream:
    """Open ``path`` (any rate and channel count) and check it holds at least one motion frame and that the
    TextGrid, when given, covers it."""
    stream = AudioStream(path)
    if int(stream.seconds * FPS) < 1:
        raise MagjaxError(f"{path}: {stream.seconds * 1000:.1f} ms of audio is shorter than one motion frame (1/{FPS} s); "
                          "give a longer recording")
    if textgrid:
        check_coverage(read_word_intervals(textgrid), stream.seconds, textgrid)
    return stream


def sample_paths(out: str, samples: int) -> list[str]:
    """``out`` for one sample, else ``OUT_k.npz`` for k = 0..samples-1."""
    if samples == 1:
        return [out]
    root, ext = os.path.splitext(out)
    return [f"{root}_{k}{ext or '.npz'}" for k in range(samples)]


def file_words(gen: Generator, stream: AudioStream, textgrid: str | None, transcript: str | None):
    """The words of one audio file: its TextGrid (checked to cover the audio), or ``transcript`` spread over
    the voiced stretches of the audio, or None."""
    words = read_word_intervals(textgrid) if textgrid else None  # read once, checked here
    if words is not None:
        check_coverage(words, stream.seconds, textgrid)
    if transcript:
        words = spread_transcript(read_transcript(transcript), np.concatenate(list(stream.blocks())))
    if words is not None and gen.vocab is None:
        log.warning("this checkpoint has no text branch (no_text variant); the words are ignored")
    return words


def _failure(path: str, exc: BaseException) -> Generated:
    if isinstance(exc, MagjaxError):
        return Generated(path, error=str(exc))
    return Generated(path, error=f"unexpected {type(exc).__name__}: {exc} (rerun it alone with --debug)")


def generate_files(checkpoint: str, audio: str, out: str, *, textgrid: str | None = None, transcript: str | None = None,
                   speaker: str | None = None, seed_motion: str | None = None, sampler: SamplerConfig = SamplerConfig(),
                   samples: int = 1, seed: int = 0, hubert_model: str | None = None, hubert_backend: str = "flax",
                   batch_size: int = BATCH_SIZE, hint: HintSpec = HintSpec(), progress: bool = False, on_progress=None,
                   generator: Generator | None = None) -> Iterator[Generated]:
    """Motion for ``audio`` (a file, or a folder of audio files) with the stage-2 run ``checkpoint``.

    One file: ``out`` is the npz (``OUT_k.npz`` for several ``samples``). A folder: ``out`` is a folder
    that gets ``<name>.npz`` per audio file; ``textgrid`` is then a folder of ``<name>.TextGrid`` files (a
    missing one means no words). ``speaker``: id or name of a training speaker (default the first).
    ``seed_motion``: a BEAT2 npz whose last frames seed the first window (default a rest pose).
    ``hint``: a motion of the audio's length kept where the spec says (``HintSpec``; one audio file only).
    All samples of all files go through ``Generator.iter_many``, ``batch_size`` sequences per sampler call
    (each motion is what it gets alone at its seed); a file is yielded once all its samples are written,
    with ``seconds`` the wall time since generation began. ``on_progress(done, total)``: windows sampled (as
    ``Generator.iter_many``). ``generator``: the run already loaded (a server's), instead of loading
    ``checkpoint``. Errors of the inputs as a whole raise
    ``MagjaxError``; a folder's bad file yields a ``Generated`` with ``error`` set, and the rest go on."""
    folder = os.path.isdir(audio)
    if textgrid and transcript:
        raise InputError("give {textgrid} or {transcript}, not both (the TextGrid already holds the words)", "textgrid", "transcript")
    if folder and transcript:
        raise InputError("{transcript} applies to one file; for a folder give {textgrid} DIR with <name>.TextGrid files",
                         "transcript", "textgrid")
    if folder:
        files_in_folder = sorted(f for f in os.listdir(audio) if f.lower().endswith(AUDIO_SUFFIXES))
        if not files_in_folder:
            raise MagjaxError(f"{audio}: no audio files ({', '.join(AUDIO_SUFFIXES)})")
    else:
        first = check_audio(audio, textgrid)
    if hint and folder:
        raise MagjaxError(f"{hint.label('motion')} applies to one audio file (the take it was recorded with), not a folder")
    hinted = hint.resolve(frames_of(len(first))) if hint else None  # checked before the model loads
    start = None if seed_motion is None else load_motion(seed_motion)
    gen = generator or Generator.load(checkpoint, hubert_model=hubert_model, hubert_backend=hubert_backend)
    hint_tokens = None if hinted is None else make_hint(gen, hinted[0], frames_of(len(first)), frames=hinted[1],
                                                         parts=hinted[2], keep=hinted[3], name=hint.motion, join=hint.join or "offset",
                                                         parts_label=hint.label("parts" if hinted[3] else "regenerate_parts"))
    seed_parts = None
    if start is not None:
        if start.num_frames < gen.model.seed_frames:
            raise MagjaxError(f"{seed_motion}: {start.num_frames} frames; the seed needs at least {gen.model.seed_frames}")
        seed_parts = gen.motion_parts(start)
    speakers = gen.model.speakers
    who = speakers.lookup(speaker if speaker is not None else speakers.speakers[0].id)
    files = []  # (audio file, output npz, TextGrid or None)
    if not folder:
        files.append((audio, out, textgrid))
    else:
        for f in files_in_folder:
            stem = os.path.splitext(f)[0]
            tg = os.path.join(textgrid, stem + ".TextGrid") if textgrid else None
            files.append((os.path.join(audio, f), os.path.join(out, stem + ".npz"), tg if tg and os.path.exists(tg) else None))
    requests, owner, pending = [], [], {}  # a request per sample; the file it belongs to; samples left per file
    info = {}
    for fi, (path, dest, tg) in enumerate(files):
        try:
            stream = check_audio(path)  # read block by block: memory does not grow with the file
            words = file_words(gen, stream, tg, transcript)
        except Exception as exc:  # noqa: BLE001 - a folder's bad file is reported and the rest go on
            if not folder:
                raise
            yield _failure(path, exc)
            continue
        info[fi] = (stream, sample_paths(dest, samples))
        pending[fi] = samples
        for k in range(samples):
            requests.append(Request(stream.blocks(), len(stream), who.index, words, seed + k, seed_parts, hint=hint_tokens))
            owner.append((fi, k))
    t0, failed = time.perf_counter(), set()
    for ri, result in gen.iter_many(requests, sampler=sampler, batch_size=batch_size, progress=progress,
                                         on_progress=on_progress):
        fi, k = owner[ri]
        stream, outputs = info[fi]
        if isinstance(result, BaseException):
            if not folder:
                raise result
            if fi not in failed:
                failed.add(fi)
                yield _failure(files[fi][0], result)
        elif fi not in failed:
            os.makedirs(os.path.dirname(os.path.abspath(outputs[k])), exist_ok=True)
            save_motion(outputs[k], result)
            frames = result.num_frames
        pending[fi] -= 1
        if pending[fi] == 0 and fi not in failed:
            yield Generated(files[fi][0], tuple(outputs), frames, stream.seconds, who, time.perf_counter() - t0)
