"""Low-level audio features on the motion frame grid (frame t at time t / fps, no cumulative drift).

Librosa features are computed at a fine hop (10 ms) and read at the exact frame times by linear
interpolation, so a 10-minute file ends as aligned as it starts (EMAGE's 16000 // 30 = 533 samples per
frame drifts by a third of a sample per frame, 0.4 s over 10 minutes).

Dimension legend: S audio samples, T motion frames, C channels.
"""

from __future__ import annotations

import librosa
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from magjax.core.conventions import FPS, ONSET_AMP_DIM, SAMPLE_RATE

FINE_HOP = 160  # 10 ms at 16 kHz


def frame_times(n_frames: int, fps: int = FPS) -> np.ndarray:
    """[T] times in seconds of motion frames (frame t starts at t / fps, EMAGE's convention)."""
    return np.arange(n_frames, dtype=np.float64) / fps


def resample_to_frames(features: np.ndarray, feature_times: np.ndarray, n_frames: int, fps: int = FPS) -> np.ndarray:
    """Linear interpolation of [N, C] features sampled at [N] times onto the T motion frame times."""
    t = frame_times(n_frames, fps)
    out = np.empty((n_frames, features.shape[1]), np.float32)
    for c in range(features.shape[1]):
        out[:, c] = np.interp(t, feature_times, features[:, c])
    return out


def mfcc(audio: np.ndarray, sample_rate: int, n_frames: int, *, fps: int = FPS, n_mfcc: int = 40) -> np.ndarray:
    """MFCCs at the motion frames.

    25 ms Hann windows (n_fft 512 at 16 kHz) every 10 ms, centred, 128 mel bands, ``n_mfcc`` coefficients.

    Args:
      audio: [S] mono float.
    Returns:
      [T, n_mfcc] float32.
    """

    hop = FINE_HOP * sample_rate // SAMPLE_RATE
    coeffs = librosa.feature.mfcc(
        y=audio.astype(np.float32), sr=sample_rate, n_mfcc=n_mfcc, n_fft=512 * sample_rate // SAMPLE_RATE,
        win_length=400 * sample_rate // SAMPLE_RATE, hop_length=hop, n_mels=128, center=True,
    )
    times = np.arange(coeffs.shape[1]) * hop / sample_rate
    return resample_to_frames(coeffs.T, times, n_frames, fps)


def onset_amplitude(audio: np.ndarray, sample_rate: int, n_frames: int, *, fps: int = FPS, window: int = 1024) -> np.ndarray:
    """EMAGE's ``onset+amplitude`` representation on the motion frames.

    Channel 0, onset: 1.0 at the frame nearest to each onset of ``librosa.onset.onset_detect``
    (EMAGE writes the onset frame numbers as sample indices, so its onsets pile up at the start of a
    clip; this is the placement it meant). Channel 1, amplitude: max |x| over the ``window`` samples
    from the frame's first sample (EMAGE's forward 1024-sample envelope, read at frame starts).

    Returns:
      [T, ONSET_AMP_DIM = 2] float32.
    """

    out = np.zeros((n_frames, ONSET_AMP_DIM), np.float32)
    onsets = librosa.onset.onset_detect(y=audio.astype(np.float32), sr=sample_rate, units="time")
    idx = np.rint(np.asarray(onsets) * fps).astype(np.int64)
    out[idx[(idx >= 0) & (idx < n_frames)], 0] = 1.0
    starts = np.rint(frame_times(n_frames, fps) * sample_rate).astype(np.int64)
    padded = np.concatenate([np.abs(audio), np.full(window, np.abs(audio[-1]) if len(audio) else 0.0)])

    env = sliding_window_view(padded, window)[np.minimum(starts, len(padded) - window)].max(axis=1)
    out[:, 1] = env
    return out
