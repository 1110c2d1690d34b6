"""Reading speech audio: any rate, any channel count, to mono float32 at the rate the model needs."""

from __future__ import annotations

import logging
import os

import numpy as np
import soundfile

from magjax.errors import DataError

log = logging.getLogger(__name__)

SAMPLE_RATE = 16000  # BEAT2's wave16k and every feature extractor in magjax


def load_audio(path: str | os.PathLike, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Read a sound file as mono float32 at ``sample_rate``.

    Stereo (or more channels) is mixed down and other rates are resampled (librosa/soxr), each with a
    log line. Errors name the file: missing, not audio, or empty.

    Returns:
      [S] float32 samples in [-1, 1].
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise DataError(f"audio file not found: {path}")
    try:
        samples, rate = soundfile.read(path, dtype="float32", always_2d=True)
    except (soundfile.LibsndfileError, RuntimeError, TypeError) as exc:
        raise DataError(f"{path}: not a readable audio file ({exc}); give a .wav/.flac/.ogg file") from None
    if samples.shape[0] == 0:
        raise DataError(f"{path}: the audio file has no samples; give a recording with speech in it")
    if samples.shape[1] > 1:
        log.info("%s: mixing %d channels down to mono", path, samples.shape[1])
    mono = samples.mean(axis=1)
    if rate != sample_rate:
        import librosa  # lazy: pulls numba

        log.info("%s: resampling %d Hz -> %d Hz", path, rate, sample_rate)
        mono = librosa.resample(mono, orig_sr=rate, target_sr=sample_rate)
    return np.ascontiguousarray(mono, dtype=np.float32)


def write_audio(path: str | os.PathLike, samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> None:
    """Write mono float samples as 16-bit PCM wav, atomically (temp file then rename)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp"
    soundfile.write(tmp, np.clip(samples, -1.0, 1.0), sample_rate, subtype="PCM_16", format="WAV")
    os.replace(tmp, path)
