"""The data configs: frozen dataclasses a config file builds and the data layer takes (which corpus to
read, what to generate, what ``magjax prepare`` extracts)."""

from __future__ import annotations

import dataclasses

from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError, MagjaxError
from magjax.core.parts import EMAGE_PARTS

SPEAKER_NAMES = ("alpha", "bravo", "charlie", "delta", "echo", "foxtrot", "golf", "hotel", "india",
                 "juliett")  # the synthetic corpus's speakers


@dataclasses.dataclass(frozen=True)
class Beat2DataConfig:
    """Which data to read.

    Attributes:
      root: the BEAT2-format root directory.
      speakers: BEAT2 speaker ids to use; empty = every speaker (EMAGE's tables use (2,), "scott").
      fps: motion rate (files at a multiple are subsampled).
      sample_rate: audio rate audio is converted to.
      additional: also train on the split's "additional" rows (EMAGE's ``additional_data``).
      smplx_model: an SMPL-X model .npz for forward kinematics; "" = the built-in skeleton.
      flat_hand_mean: smplx's flag (False adds the SMPL-X hand mean pose, as EMAGE does).
    """

    root: str = "data/synthetic"
    speakers: tuple[int, ...] = ()
    fps: int = FPS
    sample_rate: int = SAMPLE_RATE
    additional: bool = False
    smplx_model: str = ""
    flat_hand_mean: bool = False

    def train_splits(self) -> tuple[str, ...]:
        """The splits training reads: train, and BEAT2's additional clips when ``additional``."""
        return ("train", "additional") if self.additional else ("train",)


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
    """What to generate.

    Attributes:
      speakers: number of speakers (1-10).
      minutes: minutes of speech per speaker.
      clip_seconds: length of each recording; each speaker's last clip is test, the one before val.
      seed: everything is a function of the seed.
      sample_rate: audio rate (BEAT2: 16000).
      fps: motion rate (BEAT2: 30).
      test_clip_seconds: when given, the first speaker's test split is clips of these lengths (BEAT2's is
        15 files of 48-83 s) and its last regular clip trains instead.
      audio_tail_seconds: audio past the end of each clip's motion (a BEAT2 wav runs about 0.5 s longer).
    """

    speakers: int = 4
    minutes: float = 3.0
    clip_seconds: float = 30.0
    seed: int = 0
    sample_rate: int = SAMPLE_RATE
    fps: int = FPS
    test_clip_seconds: tuple = ()
    audio_tail_seconds: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "test_clip_seconds", tuple(float(x) for x in self.test_clip_seconds))
        if any(x < 4 for x in self.test_clip_seconds) or self.audio_tail_seconds < 0:
            raise MagjaxError(f"test clips must be at least 4 s and the audio tail >= 0, got {self.test_clip_seconds}, "
                              f"{self.audio_tail_seconds}")
        if not 1 <= self.speakers <= len(SPEAKER_NAMES):
            raise MagjaxError(f"--speakers must be in 1..{len(SPEAKER_NAMES)}, got {self.speakers}")
        if self.clip_seconds < 4:
            raise MagjaxError(f"clip_seconds must be at least 4 s, got {self.clip_seconds}")
        if self.clips_per_speaker < 3:
            raise MagjaxError(
                f"--minutes {self.minutes} gives {self.clips_per_speaker} clips of {self.clip_seconds:g} s per speaker; "
                "need at least 3 (train, val, test): raise --minutes or lower clip_seconds"
            )

    @property
    def clips_per_speaker(self) -> int:
        """Clips each speaker gets: ``minutes`` of ``clip_seconds`` clips."""
        return int(round(self.minutes * 60 / self.clip_seconds))


FEATURE_FIELDS = {
    "motion": tuple(p.name for p in EMAGE_PARTS),  # the part vectors magjax prepare stores
    "face": ("face",),  # the jaw and the expression coefficients (magjax.core.parts' face)
    "mfcc": ("mfcc",),
    "onset_amp": ("onset_amp",),
    "hubert": ("hubert",),
    "word_ids": ("word_ids",),
    "clap": ("clap_audio", "clap_text"),
}


@dataclasses.dataclass(frozen=True)
class PrepareConfig:
    """What ``magjax prepare`` extracts.

    Attributes:
      features: groups to extract (``motion mfcc onset_amp hubert word_ids clap``).
      window, stride: train/val windows in frames (EMAGE: 64, 20).
      n_mfcc: MFCC coefficients.
      hubert_model: HuBERT checkpoint directory (needed for ``hubert``).
      hubert_layer: hidden state to keep (-1 = last layer).
      hubert_backend: ``flax`` (magjax's port, no torch needed) or ``torch`` (transformers).
      clap_model: CLAP model directory (needed for ``clap``).
      word_vectors: fastText ``.bin`` or ``.vec`` file; empty = none.
      batch_size: windows/chunks per forward pass of the neural extractors.
      seed: seeds the random vectors of special and missing words.
    """

    features: tuple[str, ...] = ("motion", "mfcc", "onset_amp", "word_ids")
    window: int = 64
    stride: int = 20
    n_mfcc: int = 40
    hubert_model: str = ""
    hubert_layer: int = -1
    hubert_backend: str = "flax"
    clap_model: str = ""
    word_vectors: str = ""
    batch_size: int = 16
    seed: int = 0

    def __post_init__(self):
        unknown = [f for f in self.features if f not in FEATURE_FIELDS]
        if unknown:
            raise DataError(f"unknown features {unknown}; choose from {', '.join(FEATURE_FIELDS)}")
        if "hubert" in self.features and not self.hubert_model:
            raise DataError("feature 'hubert' needs a HuBERT checkpoint: --hubert-model DIR")
        if "clap" in self.features and not self.clap_model:
            raise DataError("feature 'clap' needs a CLAP model: --clap-model DIR")
        if self.window < 1 or self.stride < 1:
            raise DataError(f"window and stride must be positive, got {self.window}, {self.stride}")
