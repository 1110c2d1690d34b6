"""BEAT2-format corpora: reading the on-disk layout into typed sequence records.

Layout of a root (BEAT2's ``beat_english_v2.0.0/``, the synthetic corpus, or converted SHOW data)::

    smplxflame_30/<id>.npz     poses [T, 165] axis-angle, trans [T, 3] m, betas [300], expressions [T, 100]
    wave16k/<id>.wav           speech (16 kHz mono in BEAT2; other rates/channels are converted)
    textgrid/<id>.TextGrid     word alignment (optional per sequence)
    train_test_split.csv       columns id, type in {train, val, test, additional}
    speakers.json              optional speaker set (see magjax.readers.speakers)

Clip ids follow ``<speaker id>_<name>_<type>_<a>_<b>``: type 0 is speech (clips 1-118, emotion by clip
number), type 1 conversation.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import os
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError
from magjax.core.parts import EXPRESSION_DIM
from magjax.readers.audio import load_audio
from magjax.readers.configs import Beat2DataConfig
from magjax.readers.speakers import Speaker, SpeakerSet
from magjax.readers.textgrid import WordInterval, read_word_intervals

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test", "additional")
MOTION_DIR, AUDIO_DIR, TEXT_DIR, SPLIT_FILE = "smplxflame_30", "wave16k", "textgrid", "train_test_split.csv"

#: Emotion by clip number for speech recordings (BEAT issue #20; EMAGE ``beat_sep_lower.py``).
EMOTIONS = ("neutral", "happiness", "anger", "sadness", "contempt", "surprise", "fear", "disgust")
_EMOTION_FIRST_CLIP = (1, 65, 73, 81, 87, 95, 103, 111)


def emotion_of(recording_type: int, clip: int) -> str:
    """Emotion label of a clip.

    Speech recordings (type 0): clips 1-64 neutral, 65-72 happiness, 73-80 anger, 81-86 sadness,
    87-94 contempt, 95-102 surprise, 103-110 fear, 111-118 disgust. Conversations: neutral.
    (EMAGE's loader reads the type from the clip field by mistake, which makes every label neutral;
    this is the rule it meant.)
    """
    if recording_type != 0 or clip < 1:
        return "neutral"
    label = 0
    for k, first in enumerate(_EMOTION_FIRST_CLIP):
        if clip >= first:
            label = k
    return EMOTIONS[label]


@dataclasses.dataclass(frozen=True)
class ClipId:
    """A BEAT2 clip name ``{speaker_id}_{name}_{type}_{start}_{end}``, parsed."""

    speaker_id: int
    speaker_name: str
    recording_type: int
    start: int
    end: int

    @classmethod
    def parse(cls, clip_id: str) -> ClipId:
        """Parse a clip name; DataError naming it when it is not BEAT2's form."""
        parts = clip_id.split("_")
        try:
            if len(parts) != 5:
                raise ValueError
            return cls(int(parts[0]), parts[1], int(parts[2]), int(parts[3]), int(parts[4]))
        except ValueError:
            raise DataError(
                f"clip id {clip_id!r} is not <speaker id>_<name>_<type>_<a>_<b> (e.g. 2_scott_0_1_1)"
            ) from None


@dataclasses.dataclass(frozen=True)
class Motion:
    """SMPL-X motion of one sequence (BEAT2 npz content). T frames at ``fps``."""

    poses: np.ndarray  # [T, 165] float32 axis-angle, 55 joints
    trans: np.ndarray  # [T, 3] float32 metres
    betas: np.ndarray  # [B] float32 (BEAT2: 300)
    expressions: np.ndarray  # [T, 100] float32 FLAME expression coefficients (the face; zeros for a body-only motion)
    fps: int = FPS

    @property
    def num_frames(self) -> int:
        """Frames of the motion."""
        return self.poses.shape[0]

    @classmethod
    def from_poses(cls, poses: np.ndarray, trans: np.ndarray, expressions: np.ndarray | None = None, fps: int = FPS) -> Motion:
        """Generated motion: ``poses`` [T, 165], ``trans`` [T, 3], ``expressions`` [T, 100] (None: zeros), BEAT2's
        neutral body shape (zero betas)."""
        expressions = np.zeros((len(poses), 100), np.float32) if expressions is None else np.asarray(expressions, np.float32)
        return cls(poses, trans, np.zeros(300, np.float32), expressions, fps)


@dataclasses.dataclass(frozen=True)
class Beat2Sequence:
    """One BEAT2 sequence: motion, audio, words and labels."""

    id: str
    split: str
    speaker: Speaker
    recording_type: int
    emotion: str
    motion: Motion
    audio: np.ndarray | None  # [S] float32 mono at sample_rate, None when not loaded
    sample_rate: int
    words: tuple[WordInterval, ...] | None  # None when there is no TextGrid

    @property
    def num_frames(self) -> int:
        """Frames of the sequence's motion."""
        return self.motion.num_frames

    @property
    def duration(self) -> float:
        """Motion duration in seconds."""
        return self.motion.num_frames / self.motion.fps




def _finite(path, key, arr):
    if not np.all(np.isfinite(arr)):
        bad = int(np.sum(~np.isfinite(arr)))
        raise DataError(f"{path}: '{key}' has {bad} NaN/Inf values; fix or drop this file")


#: the largest array a motion npz may hold (an hour of 120 fps poses as float64 is about 570 MB)
MAX_MOTION_ARRAY_BYTES = 2**30
_MOTION_KEYS = ("poses", "trans", "betas", "expressions")


def _check_members(path: str) -> None:
    """Each array ``load_motion`` reads, checked from its zip entry and ``.npy`` header before numpy allocates it: a
    real number type, no larger than ``MAX_MOTION_ARRAY_BYTES``, and no more data claimed than the entry stores."""
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        for key in (*_MOTION_KEYS, "mocap_frame_rate"):
            if f"{key}.npy" not in names:
                continue
            info = zf.getinfo(f"{key}.npy")
            if info.file_size > MAX_MOTION_ARRAY_BYTES:
                raise DataError(f"{path}: '{key}' is {info.file_size / 2**20:.0f} MB, over the limit of "
                                f"{MAX_MOTION_ARRAY_BYTES / 2**20:.0f} MB for a motion array; split the take into clips")
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, _, dtype = read(fh)
            if dtype.kind not in "fiu":
                raise DataError(f"{path}: '{key}' holds {dtype} values, not numbers; a BEAT2 npz holds float arrays")
            if int(np.prod(shape, dtype=np.int64)) * dtype.itemsize > info.file_size:
                raise DataError(f"{path}: '{key}' claims a {list(shape)} array but its entry stores {info.file_size} bytes; "
                                "the file is damaged")


def _frame_rate(path: str, value: np.ndarray) -> int:
    """The file's ``mocap_frame_rate``: one positive whole number of frames a second."""
    rate = float(value.reshape(-1)[0]) if value.size == 1 else float("nan")
    if not (np.isfinite(rate) and rate == round(rate) and 1 <= rate <= 10_000):
        shown = value.reshape(-1)[:3].tolist() if value.size else "nothing"
        raise DataError(f"{path}: 'mocap_frame_rate' is {shown}, not a frame rate (one whole number of frames a "
                        "second, e.g. 30 or 120); fix the key or drop it (30 fps is assumed without it)")
    return int(rate)


def load_motion(path: str | os.PathLike, fps: int = FPS) -> Motion:
    """Read and check a BEAT2 motion npz, subsampling to ``fps`` when the file has a multiple of it. The file may come
    from anyone: its arrays are checked from their headers before they are read (``_check_members``), and anything
    that is not a BEAT2 motion is one ``DataError`` line naming the file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DataError(f"motion file not found: {path}")
    try:
        _check_members(path)
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in _MOTION_KEYS if k not in data.files]
            if missing:
                raise DataError(f"{path}: missing keys {missing}; a BEAT2 npz has poses, trans, betas, expressions")
            arrays = {k: np.asarray(data[k]) for k in _MOTION_KEYS}
            file_fps = _frame_rate(path, np.asarray(data["mocap_frame_rate"])) if "mocap_frame_rate" in data.files else FPS
    except DataError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError, NotImplementedError) as exc:
        raise DataError(f"{path}: cannot read the npz ({type(exc).__name__}: {str(exc)[:100]}); the file is truncated or not an "
                        f"npz") from None
    poses, trans = arrays["poses"], arrays["trans"]
    if poses.ndim != 2 or poses.shape[1] != 165:
        raise DataError(f"{path}: 'poses' must be [T, 165] axis-angle for 55 SMPL-X joints, got {poses.shape}")
    n = poses.shape[0]
    if n == 0:
        raise DataError(f"{path}: 'poses' has no frames")
    if trans.shape != (n, 3):
        raise DataError(f"{path}: 'trans' must be [{n}, 3] to match poses, got {trans.shape}")
    betas = arrays["betas"].reshape(-1) if arrays["betas"].ndim <= 1 or arrays["betas"].shape[0] == 1 else None
    if betas is None:
        betas = arrays["betas"][0]  # per-frame betas (some exports tile them); BEAT2 betas are constant
    expressions = arrays["expressions"]
    if expressions.ndim != 2 or expressions.shape != (n, EXPRESSION_DIM):
        raise DataError(f"{path}: 'expressions' must be [{n}, {EXPRESSION_DIM}] (BEAT2's FLAME coefficients, one row per pose), "
                        f"got {list(expressions.shape)}; pad fewer coefficients with zeros to {EXPRESSION_DIM}")
    for key, arr in (("poses", poses), ("trans", trans), ("betas", betas), ("expressions", expressions)):
        _finite(path, key, arr)
    if file_fps != fps:
        if file_fps % fps:
            raise DataError(f"{path}: motion at {file_fps} fps cannot be subsampled to {fps} fps; resample it to a multiple of {fps}")
        step = file_fps // fps
        log.info("%s: subsampling %d fps -> %d fps", path, file_fps, fps)
        poses, trans, expressions = poses[::step], trans[::step], expressions[::step]
    f32 = lambda a: np.ascontiguousarray(a, np.float32)
    return Motion(f32(poses), f32(trans), f32(betas), f32(expressions), fps)


_POSE_GROUPS = (("body", 0, 22), ("jaw", 22, 23), ("eyes", 23, 25), ("left hand", 25, 40), ("right hand", 40, 55))


def describe_motion(path: str | os.PathLike) -> dict:
    """What a BEAT2-format motion file holds, checked as ``load_motion`` checks it: ``{"path", "frames", "fps",
    "seconds"}`` as stored, ``"frames_30"`` (at magjax's 30 fps), ``"arrays"`` ({key: shape} of the BEAT2 keys),
    ``"moving"`` (the pose groups that move: body, jaw, eyes, hands), ``"face"`` and ``"travels"`` (whether the
    expressions and the translation are non-zero), and the file's ``"model"`` and ``"gender"`` fields (None when
    absent)."""
    path = os.fspath(path)
    motion = load_motion(path)  # every check, the arrays' headers first
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: list(data[k].shape) for k in _MOTION_KEYS}
        fields = {k: str(data[k].reshape(-1)[0]) if k in data.files and data[k].dtype.kind in "US" and data[k].size == 1 else None
                  for k in ("model", "gender")}
        fps = int(data["mocap_frame_rate"].reshape(-1)[0]) if "mocap_frame_rate" in data.files else FPS
    frames = arrays["poses"][0]
    joints = motion.poses.reshape(len(motion.poses), 55, 3)
    spread = np.ptp(joints, axis=0).max(-1) if len(joints) > 1 else np.zeros(55)
    moving = [name for name, a, b in _POSE_GROUPS if spread[a:b].max() > 1e-4]
    return {"path": path, "frames": frames, "fps": fps, "seconds": frames / fps, "frames_30": motion.num_frames,
            "arrays": arrays, "moving": moving, "face": bool(np.abs(motion.expressions).max() > 0),
            "travels": bool(np.ptp(motion.trans, axis=0).max() > 1e-4) if len(motion.trans) > 1 else False, **fields}


def save_motion(path: str | os.PathLike, motion: Motion) -> None:
    """Write a BEAT2-format npz (the keys and dtypes BEAT2, EMAGE and the SMPL-X Blender add-on read)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp.npz"
    np.savez(
        tmp,
        poses=motion.poses.astype(np.float32),
        trans=motion.trans.astype(np.float32),
        betas=motion.betas.astype(np.float32),
        expressions=motion.expressions.astype(np.float32),
        model=np.asarray("smplx2020"),
        gender=np.asarray("neutral"),
        mocap_frame_rate=np.asarray(motion.fps),
    )
    os.replace(tmp, path)




class Beat2Corpus:
    """A BEAT2-format root directory.

    Example::

        corpus = Beat2Corpus("data/synthetic")
        for seq in corpus.sequences(split="train", speakers=[2]):
            seq.motion.poses, seq.audio, seq.words
    """

    def __init__(self, root: str | os.PathLike, *, fps: int = FPS, sample_rate: int = SAMPLE_RATE):
        self.root = os.fspath(root)
        self.fps, self.sample_rate = fps, sample_rate
        if not os.path.isdir(self.root):
            raise DataError(f"data root not found: {self.root}; make one with: magjax make-data synthetic --out {self.root}")
        split_path = os.path.join(self.root, SPLIT_FILE)
        if not os.path.exists(split_path):
            raise DataError(f"{self.root}: no {SPLIT_FILE}; a BEAT2 root has smplxflame_30/, wave16k/, textgrid/ and {SPLIT_FILE}")
        self.speaker_set = SpeakerSet.for_root(self.root)
        self._split: dict[str, str] = {}
        with open(split_path, newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"id", "type"} <= set(reader.fieldnames):
                raise DataError(f"{split_path}: needs columns 'id' and 'type', got {reader.fieldnames}")
            for row in reader:
                clip, kind = row["id"].strip(), row["type"].strip()
                if kind not in SPLITS:
                    raise DataError(f"{split_path}: row {clip!r} has type {kind!r}; allowed: {', '.join(SPLITS)}")
                ClipId.parse(clip)
                self._split[clip] = kind

    def __len__(self) -> int:
        return len(self._split)

    def path(self, kind: str, clip_id: str) -> str:
        """The file of ``clip_id``'s ``kind`` (motion, audio or text) under the root."""
        sub, ext = {"motion": (MOTION_DIR, ".npz"), "audio": (AUDIO_DIR, ".wav"), "text": (TEXT_DIR, ".TextGrid")}[kind]
        return os.path.join(self.root, sub, clip_id + ext)

    def ids(self, split: str | Sequence[str] | None = None, speakers: Iterable[int | str] | None = None) -> list[str]:
        """Clip ids in csv order, filtered by split(s) and by speaker ids or names."""
        splits = (split,) if isinstance(split, str) else tuple(split) if split is not None else SPLITS
        for s in splits:
            if s not in SPLITS:
                raise DataError(f"unknown split {s!r}; choose from {', '.join(SPLITS)}")
        wanted = None if speakers is None else {self.speaker_set.lookup(s).id for s in speakers}
        return [
            c for c, k in self._split.items()
            if k in splits and (wanted is None or ClipId.parse(c).speaker_id in wanted)
        ]

    def speaker_of(self, clip_id: str) -> Speaker:
        """The speaker of ``clip_id``; DataError when the clip's name and the corpus's speakers disagree."""
        cid = ClipId.parse(clip_id)
        speaker = self.speaker_set.lookup(cid.speaker_id)
        if speaker.name != cid.speaker_name:
            raise DataError(
                f"clip {clip_id}: speaker {cid.speaker_id} is named {speaker.name!r} in this corpus, not {cid.speaker_name!r}; "
                "fix the file name or the root's speakers.json"
            )
        return speaker

    def load(self, clip_id: str, *, audio: bool = True, text: bool = True) -> Beat2Sequence:
        """Read one sequence; audio (converted to mono at ``sample_rate``) and words are optional."""
        if clip_id not in self._split:
            raise DataError(f"clip {clip_id!r} is not in {os.path.join(self.root, SPLIT_FILE)}")
        cid = ClipId.parse(clip_id)
        motion = load_motion(self.path("motion", clip_id), self.fps)
        samples = load_audio(self.path("audio", clip_id), self.sample_rate) if audio else None
        words = None
        if text and os.path.exists(self.path("text", clip_id)):
            words = read_word_intervals(self.path("text", clip_id))
            end = max((w.end for w in words), default=0.0)
            length = motion.num_frames / motion.fps
            if end > length + 1.0:
                raise DataError(
                    f"{self.path('text', clip_id)}: TextGrid runs to {end:.2f} s but the motion lasts {length:.2f} s; "
                    "it belongs to another recording"
                )
        return Beat2Sequence(
            id=clip_id,
            split=self._split[clip_id],
            speaker=self.speaker_of(clip_id),
            recording_type=cid.recording_type,
            emotion=emotion_of(cid.recording_type, cid.start),
            motion=motion,
            audio=samples,
            sample_rate=self.sample_rate,
            words=words,
        )

    def sequences(self, split=None, speakers=None, **kwargs) -> Iterator[Beat2Sequence]:
        """``load`` every id of ``ids(split, speakers)``."""
        for clip_id in self.ids(split, speakers):
            yield self.load(clip_id, **kwargs)

    def summary(self, split=None, speakers=None) -> list[dict]:
        """Read (and so validate) every selected sequence; one row per (split, speaker). ``face``: sequences whose
        expression coefficients move (a body-only export writes zeros)."""
        rows: dict[tuple[str, str], dict] = {}
        for seq in self.sequences(split, speakers):
            key = (seq.split, seq.speaker.name)
            row = rows.setdefault(key, {"split": seq.split, "speaker": f"{seq.speaker.id}_{seq.speaker.name}",
                                        "sequences": 0, "minutes": 0.0, "frames": 0, "words": 0, "no_textgrid": 0, "face": 0})
            row["sequences"] += 1
            row["face"] += bool(np.any(seq.motion.expressions))  # a moving face, not a body-only export's zeros
            row["frames"] += seq.num_frames
            row["minutes"] += seq.duration / 60
            if seq.words is None:
                row["no_textgrid"] += 1
            else:
                row["words"] += sum(1 for w in seq.words if w.word)
        order = {s: i for i, s in enumerate(SPLITS)}
        return [rows[k] for k in sorted(rows, key=lambda k: (order[k[0]], k[1]))]

    @classmethod
    def from_config(cls, cfg: Beat2DataConfig) -> Beat2Corpus:
        """The corpus of a ``Beat2DataConfig`` (root, fps, sample rate)."""
        return cls(cfg.root, fps=cfg.fps, sample_rate=cfg.sample_rate)
