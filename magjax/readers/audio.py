"""Reading speech audio: any rate, any channel count, to mono float32 at the rate the model needs."""

from __future__ import annotations

import logging
import os

import numpy as np
import soundfile
import soxr

from magjax.core.conventions import SAMPLE_RATE
from magjax.core.errors import DataError

log = logging.getLogger(__name__)


def first_non_finite(x: np.ndarray) -> int | None:
    """Index of the first NaN or inf sample of ``x``, or None when every sample is finite."""
    if np.all(np.isfinite(x)):
        return None
    return int(np.flatnonzero(~np.isfinite(x))[0])


class AudioStream:
    """A sound file read block by block as mono float32 at ``sample_rate``: memory bounded by the block,
    whatever the file's length, rate or channel count.

    ``len(stream)`` is the number of output samples (known before reading: ``ceil(frames * rate_out /
    rate_in)``, librosa.resample's length); ``blocks()`` yields [<= block] float32 arrays that add up to
    exactly that many samples. Other rates go through soxr's streaming resampler (the HQ quality librosa
    uses); more channels are averaged. Errors name the file: missing, not audio, empty, damaged, or holding
    NaN/inf samples (a float file can).
    """

    def __init__(self, path: str | os.PathLike, sample_rate: int = SAMPLE_RATE, block_seconds: float = 30.0):
        self.path = os.fspath(path)
        if not os.path.exists(self.path):
            raise DataError(f"audio file not found: {self.path}")
        try:
            info = soundfile.info(self.path)
        except (soundfile.LibsndfileError, RuntimeError, TypeError) as exc:
            raise DataError(f"{self.path}: not a readable audio file ({exc}); give a .wav/.flac/.ogg file") from None
        if info.frames <= 0:
            raise DataError(f"{self.path}: the audio file has no samples; give a recording with speech in it")
        self.rate, self.channels, self.sample_rate = int(info.samplerate), int(info.channels), sample_rate
        self.frames = int(info.frames)
        self.block = max(1, int(block_seconds * self.rate))
        self.n_samples = self.frames if self.rate == sample_rate else int(np.ceil(self.frames * sample_rate / self.rate))

    def __len__(self) -> int:
        return self.n_samples

    @property
    def seconds(self) -> float:
        """The stream's duration in seconds at the output rate."""
        return self.n_samples / self.sample_rate

    def blocks(self):
        """Yield the audio as mono float32 blocks [<= block] at ``sample_rate`` (mixed down and resampled as read);
        DataError at a non-finite sample."""
        if self.channels > 1:
            log.info("%s: mixing %d channels down to mono", self.path, self.channels)
        resampler = None
        if self.rate != self.sample_rate:
            log.info("%s: resampling %d Hz -> %d Hz", self.path, self.rate, self.sample_rate)
            resampler = soxr.ResampleStream(self.rate, self.sample_rate, 1, dtype="float32", quality="HQ")
        left = self.n_samples
        try:
            with soundfile.SoundFile(self.path) as f:
                done = 0
                while left > 0:
                    block = f.read(self.block, dtype="float32", always_2d=True)
                    bad = first_non_finite(block.reshape(-1))
                    if bad is not None:
                        at = (done + bad // self.channels) / self.rate
                        raise DataError(f"{self.path}: a non-finite sample (NaN or inf) at {at:.3f} s; the float data is "
                                        "damaged: re-export the recording (e.g. as 16-bit PCM)")
                    done += len(block)
                    last = len(block) < self.block or f.tell() >= self.frames
                    mono = np.ascontiguousarray(block.mean(axis=1), np.float32)
                    out = resampler.resample_chunk(mono, last=last) if resampler is not None else mono
                    if last and len(out) < left:  # the resampler's tail can be a sample short
                        if left - len(out) > self.sample_rate:  # a header that claims more than the file holds
                            raise DataError(f"{self.path}: the file holds {(self.n_samples - left + len(out)) / self.sample_rate:.1f} s "
                                            f"of the {self.seconds:.1f} s its header gives; it is truncated or damaged: "
                                            "copy or re-export it")
                        out = np.concatenate([out, np.zeros(left - len(out), np.float32)])
                    out = out[:left]
                    left -= len(out)
                    if len(out):
                        yield out
                    if last:
                        break
        except (soundfile.LibsndfileError, RuntimeError) as exc:
            raise DataError(f"{self.path}: the audio file is damaged ({exc}); re-export it") from None


def load_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Read a sound file as mono float32 at ``sample_rate`` (``AudioStream``'s blocks, joined).

    Returns:
      [S] float32 samples in [-1, 1].
    """
    stream = AudioStream(path, sample_rate)
    return np.ascontiguousarray(np.concatenate(list(stream.blocks())), dtype=np.float32)


def write_audio(path: str | os.PathLike, samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> None:
    """Write mono float samples as 16-bit PCM wav, atomically (temp file then rename)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp"
    soundfile.write(tmp, np.clip(samples, -1.0, 1.0), sample_rate, subtype="PCM_16", format="WAV")
    os.replace(tmp, path)
