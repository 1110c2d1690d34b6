"""FGD, beat consistency (BC) and L1 diversity, following EMAGE's code (``utils/metric.py``, OLD code base).

Units: joint positions in metres at 30 fps, audio at 16 kHz, times in seconds. Published tables scale
FGD and BC by 10 (EMAGE's "x10^-1" header is a mislabel: its maintainer meant x10); the functions here
return raw values.
"""

from __future__ import annotations

import librosa
import numpy as np
import scipy.linalg
from scipy.signal import argrelextrema

from magjax.body import default_body_model
from magjax.body.frames import joint_positions
from magjax.core.conventions import FPS, SAMPLE_RATE

#: EMAGE's BC joints: spine1-3, neck, collars, head, shoulders, elbows, wrists.
BC_JOINTS = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)


def frechet_distance(feats_a, feats_b, eps: float = 1e-6) -> float:
    """||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a S_b)^(1/2)), in float64 (pytorch-fid's recipe).

    Args:
      feats_a: [N, D]; feats_b: [M, D] (e.g. 240-d FGD evaluator features).
    When the matrix square root is not finite, ``eps * I`` is added to both covariances; a complex result
    with a non-negligible imaginary diagonal (> 1e-3) raises, a negligible one is dropped.
    """
    a, b = np.asarray(feats_a, np.float64), np.asarray(feats_b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"features must be [N, D] and [M, D] with the same D, got {a.shape} and {b.shape}")
    mu_a, mu_b = a.mean(0), b.mean(0)
    s_a, s_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    covmean = scipy.linalg.sqrtm(s_a @ s_b)
    if not np.all(np.isfinite(covmean)):
        offset = np.eye(s_a.shape[0]) * eps
        covmean = scipy.linalg.sqrtm((s_a + offset) @ (s_b + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=1e-3):
            raise ValueError(f"imaginary component {np.max(np.abs(covmean.imag))} in the covariance square root")
        covmean = covmean.real
    diff = mu_a - mu_b
    return float(diff @ diff + np.trace(s_a) + np.trace(s_b) - 2.0 * np.trace(covmean))


def joint_speed(joints, fps: int = FPS) -> np.ndarray:
    """[T, J, 3] -> [T, J] speed (m/s): forward difference at the start, central inside, backward at the end."""
    x = np.asarray(joints, np.float64)
    dt = 1.0 / fps
    vel = np.concatenate([(x[1:2] - x[:1]) / dt, (x[2:] - x[:-2]) / (2 * dt), (x[-1:] - x[-2:-1]) / dt], axis=0)
    return np.linalg.norm(vel, axis=-1)


def mean_joint_speed(corpus, split: str = "train", body=None) -> np.ndarray:
    """Per-joint mean speed [J] (m/frame) over the motion of ``split`` of a ``Beat2Corpus``, forward
    kinematics with translation: BC's normaliser (EMAGE computes it on the training split)."""
    body = body or default_body_model()
    speeds = [joint_speed(joint_positions(body, s.motion.poses, s.motion.betas, s.motion.trans))
              for s in corpus.sequences(split, audio=False, text=False)]
    return np.mean(np.concatenate(speeds), axis=0)


def motion_beats(joints, mean_velocity, *, fps: int = FPS, order: int = 7, threshold: float = 0.3, margin: int = 60,
                 emage_offset: bool = True) -> list[np.ndarray]:
    """Per joint, the motion beats in seconds from ``margin`` frames in: local minima (``argrelextrema``,
    ``order``) of the speed normalised by ``mean_velocity`` on frames [margin, T - margin), kept when the
    normalised speed exceeds ``threshold``.

    EMAGE quirk (``emage_offset=True``, its behaviour): the threshold is looked up at the minimum's
    *slice-relative* index in the full sequence, i.e. ``margin`` frames early. ``False`` uses the minimum's
    own frame.
    """
    speed = joint_speed(joints, fps) / np.asarray(mean_velocity, np.float64)[None]
    n = speed.shape[0]
    beats = []
    for j in range(speed.shape[1]):
        seg = speed[margin : n - margin, j]
        minima = argrelextrema(seg, np.less, order=order)[0]
        lookup = minima if emage_offset else minima + margin
        keep = minima[speed[np.clip(lookup, 0, n - 1), j] > threshold]
        beats.append(keep / fps)
    return beats


#: Where BC's audio window ends (it starts ``margin`` frames in):
#: ``file``: EMAGE's original evaluation (``emage_trainer.py`` test loop): the audio up to the motion's end,
#: then cut at ``margin`` frames before the end of the whole file, ``audio[:int(sr / fps * T)][a : S - a]``
#: with ``a = int(margin * (sr / fps))`` and ``S`` the file's length in samples. A BEAT2 wav is only about
#: 0.5 s longer than its motion, so its last ~1.5 s give no onsets.
#: ``margin``: EMAGE's newer evaluation tools (``emage_evaltools``): ``audio[a : int((T - margin) / fps * sr)]``.
AUDIO_ENDS = ("file", "margin")


def audio_window(audio, sample_rate: int = SAMPLE_RATE, *, n_frames: int, fps: int = FPS, margin: int = 60,
                 end: str = "file", file_samples: int | None = None) -> np.ndarray:
    """The audio BC detects onsets on (see ``AUDIO_ENDS``): [S] -> [S'], starting ``margin`` frames in.

    Args:
      audio: [S] mono at ``sample_rate``, from the start of the recording.
      n_frames: T, the length of the motion scored.
      file_samples: the length of the whole audio file in samples (``end="file"``); None: ``len(audio)``.
    """
    y = np.asarray(audio, np.float32)
    a = int(margin * (sample_rate / fps))
    if end == "file":
        total = len(y) if file_samples is None else int(file_samples)
        return y[: int(sample_rate / fps * n_frames)][a : max(a, total - a)]
    if end == "margin":
        return y[a : max(a, int((n_frames - margin) / fps * sample_rate))]
    raise ValueError(f"unknown BC audio end {end!r}: use one of {', '.join(AUDIO_ENDS)}")


def audio_beats(audio, sample_rate: int = SAMPLE_RATE, *, n_frames: int, fps: int = FPS, margin: int = 60,
                end: str = "file", file_samples: int | None = None) -> np.ndarray:
    """librosa onsets (hop 512, seconds from ``margin`` frames in) of ``audio_window``'s audio."""
    y = audio_window(audio, sample_rate, n_frames=n_frames, fps=fps, margin=margin, end=end, file_samples=file_samples)
    if len(y) < 2048:
        return np.zeros(0)
    return librosa.onset.onset_detect(y=y, sr=sample_rate, hop_length=512, units="time")


def load_audio_like_emage(path, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """A wav read as EMAGE's original evaluation reads it for BC: ``librosa.load(path)`` (which resamples to
    librosa's default 22 050 Hz) and then ``librosa.resample`` to ``sample_rate``: [S] float32."""
    y, sr = librosa.load(path)
    return np.asarray(librosa.resample(y, orig_sr=sr, target_sr=sample_rate), np.float32)


def beat_alignment_score(motion_times, audio_times, sigma: float) -> float:
    """EMAGE's GAHR: mean over audio onsets of exp(-d^2 / (2 sigma^2)), d = distance to the nearest motion
    beat (0 for an onset when there is no motion beat). No onsets: 0."""
    audio_times, motion_times = np.asarray(audio_times, np.float64), np.asarray(motion_times, np.float64)
    if len(audio_times) == 0:
        return 0.0
    if len(motion_times) == 0:
        return 0.0
    d = np.min(np.abs(audio_times[:, None] - motion_times[None, :]), axis=1)
    return float(np.mean(np.exp(-(d**2) / (2 * sigma**2))))


def beat_consistency(joints, audio, *, mean_velocity, fps: int = FPS, sample_rate: int = SAMPLE_RATE, sigma: float = 0.3,
                     order: int = 7, threshold: float = 0.3, margin: int = 60, emage_offset: bool = True,
                     audio_end: str = "file", file_samples: int | None = None) -> float:
    """BC of one sequence (EMAGE's original recipe, ``alignment(0.3, 7)``): mean over the 13 upper-body
    joints of the alignment score between audio onsets and motion beats, both from 2 s in.

    Args:
      joints: [T, 55, 3] forward-kinematics positions of the generated motion (metres).
      audio: [S] 16 kHz mono, the recording from its start (at least T frames long for EMAGE's window).
      mean_velocity: [55] mean joint speeds of the dataset (EMAGE's ``mean_vel_smplxflame_30.npy``).
      sigma: 0.3 s for BEAT2, 0.5 s for TalkSHOW (EMAGE's newer README).
      threshold: 0.3 in EMAGE's original code, 0.1 in its newer evaluation tools.
      audio_end, file_samples: where the onsets stop (``AUDIO_ENDS``; ``audio_window``): ``file`` needs the
        length of the whole audio file (None: ``len(audio)``, right when ``audio`` is the whole file).
    """
    joints = np.asarray(joints)
    beats = motion_beats(joints, mean_velocity, fps=fps, order=order, threshold=threshold, margin=margin,
                         emage_offset=emage_offset)
    onsets = audio_beats(audio, sample_rate, n_frames=joints.shape[0], fps=fps, margin=margin, end=audio_end,
                         file_samples=file_samples)
    return float(np.mean([beat_alignment_score(beats[j], onsets, sigma) for j in BC_JOINTS]))


def dataset_beat_consistency(scores, lengths, margin: int = 60) -> float:
    """EMAGE's dataset BC: per-sequence BC weighted by (T - 2 * margin) frames."""
    w = np.asarray(lengths, np.float64) - 2 * margin
    return float(np.sum(np.asarray(scores) * w) / np.sum(w))


def l1_diversity(joints_list) -> float:
    """EMAGE's L1div: per sequence subtract the temporal mean of the [T, 55 * 3] positions, sum |.| over
    frames and dims; the grand total divided by the total number of frames."""
    total, frames = 0.0, 0
    for joints in joints_list:
        x = np.asarray(joints, np.float64).reshape(len(joints), -1)
        total += float(np.abs(x - x.mean(0)).sum())
        frames += len(x)
    return total / frames


def loudness_envelope(audio, n_frames: int, sample_rate: int = SAMPLE_RATE, fps: int = FPS, frame_s: float = 0.1) -> np.ndarray:
    """[n_frames] log RMS loudness (``frame_s``-second frames, 100 ms by default, every 10 ms, read at the motion
    frame times)."""

    hop = sample_rate // 100
    rms = librosa.feature.rms(y=np.asarray(audio, np.float32), frame_length=int(round(sample_rate * frame_s)), hop_length=hop)[0]
    t = np.arange(n_frames) / fps * 100.0
    return np.interp(t, np.arange(len(rms)), np.log(rms + 1e-4))


def wrist_loudness_correlation(joints, audio, *, sample_rate: int = SAMPLE_RATE, fps: int = FPS) -> float:
    """magjax's audio-motion coupling diagnostic (not a literature metric): Pearson r between the loudness
    envelope and the mean wrist height above the pelvis (joints 20, 21 vs 0) over the sequence.

    Speakers raise their hands as they speak up; the synthetic corpus builds that in (r ~ 0.5 in its
    ground truth). Unlike BC it compares the two signals frame by frame, so motion generated from
    shuffled audio scores ~0 against the true audio while jitter does not raise it."""
    j = np.asarray(joints, np.float64)
    height = j[:, 20:22, 1].mean(1) - j[:, 0, 1]
    loud = loudness_envelope(audio, len(j), sample_rate, fps)
    if np.std(height) < 1e-9 or np.std(loud) < 1e-9:
        return 0.0
    return float(np.corrcoef(height, loud)[0, 1])
