"""``magjax prepare``: turn a BEAT2-format root into a feature cache (see magjax/data/cache.py).

Per sequence, on the 30 fps motion grid, truncated to whole seconds of min(motion, audio) as EMAGE does:

* ``motion``  -> ``upper`` [T, 78], ``hands`` [T, 180], ``lower`` [T, 61] (rot6d rows, trans, foot contact)
* ``face``    -> ``face`` [T, 106] (the jaw's rot6d and the 100 expression coefficients: ``magjax.core.parts``' face)
* ``mfcc``    -> ``mfcc`` [T, n_mfcc]
* ``onset_amp`` -> ``onset_amp`` [T, 2] (EMAGE's onset + amplitude)
* ``hubert``  -> ``hubert`` [T, D] (needs ``hubert_model``)
* ``word_ids`` -> ``word_ids`` [T] int32 (vocabulary built from the training split; PAD without a TextGrid)
* ``clap``    -> ``clap_audio``, ``clap_text`` [N_windows, D] per window (needs ``clap_model``)

plus, when ``word_vectors`` is set, ``word_vectors.npy`` [V, D] for the vocabulary. Train/val windows are
``window`` frames every ``stride`` frames; each test sequence is one window of its full length.
Sequences finished before an interruption are kept and not recomputed.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os

import librosa
import ml_collections
import numpy as np
from tqdm import tqdm

from magjax.body import motion_to_parts, resolve_body_model
from magjax.core.config import to_dataclass
from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.core.parts import PARTS
from magjax.data.cache import FORMAT, MANIFEST, VERSION, save_json, save_npy
from magjax.features import audio as afeat
from magjax.features.clap import ClapEmbedder
from magjax.features.hubert import HubertFeatures
from magjax.features.text import Vocabulary, load_word_vectors, word_ids_per_frame
from magjax.readers.beat2 import Beat2Corpus
from magjax.readers.configs import FEATURE_FIELDS, Beat2DataConfig, PrepareConfig

log = logging.getLogger(__name__)

WINDOW_FIELDS = ("clap_audio", "clap_text")
SPLIT_ORDER = ("train", "val", "test")




def window_starts(n_frames: int, window: int, stride: int) -> np.ndarray:
    """EMAGE's train/val windows: floor((T - window) / stride) + 1 starts, every ``stride`` frames."""
    if n_frames < window:
        return np.zeros(0, np.int64)
    return np.arange((n_frames - window) // stride + 1, dtype=np.int64) * stride


class _Extractors:
    """Builds each extractor once, on first use, and records its provenance."""

    def __init__(self, cfg: PrepareConfig, data: Beat2DataConfig):
        self.cfg, self.data = cfg, data
        self._hubert = self._clap = self._body = None

    def provenance(self, group: str) -> dict:
        cfg = self.cfg
        if group == "motion":
            return {"extractor": "magjax.body", "rot6d": "first two rows of R", "smplx_model": self.data.smplx_model or "builtin",
                    "flat_hand_mean": self.data.flat_hand_mean, "foot_contact": "EMAGE, 0.01 m/frame"}
        if group == "face":
            return {"extractor": "magjax.body", "rot6d": "first two rows of R", "expressions": "BEAT2's, the first 100"}
        if group == "mfcc":
            return {"extractor": "librosa.feature.mfcc", "librosa": librosa.__version__, "n_mfcc": cfg.n_mfcc,
                    "n_fft": 512, "win_length": 400, "hop": 160, "n_mels": 128, "to_frames": "linear interpolation at t/fps"}
        if group == "onset_amp":
            return {"extractor": "librosa.onset.onset_detect + max|x| over 1024 samples", "librosa": librosa.__version__}
        if group == "word_ids":
            return {"extractor": "magjax.features.text", "rule": "EMAGE: first interval containing t; silence PAD, OOV UNK"}
        if group == "hubert":
            return self.hubert.provenance
        if group == "clap":
            return self.clap.provenance
        raise KeyError(group)

    @property
    def body(self):
        if self._body is None:
            self._body = resolve_body_model(self.data.smplx_model or None)
        return self._body

    @property
    def hubert(self):
        if self._hubert is None:
            self._hubert = HubertFeatures(self.cfg.hubert_model, self.cfg.hubert_layer, backend=self.cfg.hubert_backend,
                                          batch_size=self.cfg.batch_size)
        return self._hubert

    @property
    def clap(self):
        if self._clap is None:
            self._clap = ClapEmbedder(self.cfg.clap_model, batch_size=self.cfg.batch_size, seed=self.cfg.seed)
        return self._clap


def _window_text(words, start, length, fps):
    if not words:
        return ""
    t0, t1 = start / fps, (start + length) / fps
    return " ".join(w.word for w in words if w.word and w.end > t0 and w.start < t1)


def _compute(seq, n, groups, ex: _Extractors, vocab, windows):

    cfg, sr = ex.cfg, seq.sample_rate
    out = {}
    for group in groups:
        if group == "motion":
            m = seq.motion
            out.update(motion_to_parts(ex.body, m.poses[:n], m.trans[:n], m.betas, m.expressions[:n],
                                       flat_hand_mean=ex.data.flat_hand_mean))
        elif group == "face":
            m = seq.motion
            out.update(motion_to_parts(ex.body, m.poses[:n], m.trans[:n], m.betas, m.expressions[:n],
                                       flat_hand_mean=ex.data.flat_hand_mean, parts=(PARTS["face"],)))
        elif group == "mfcc":
            out["mfcc"] = afeat.mfcc(seq.audio, sr, n, n_mfcc=cfg.n_mfcc)
        elif group == "onset_amp":
            out["onset_amp"] = afeat.onset_amplitude(seq.audio, sr, n)
        elif group == "hubert":
            out["hubert"] = ex.hubert(seq.audio, n)
        elif group == "word_ids":
            out["word_ids"] = word_ids_per_frame(seq.words, n, vocab)
        elif group == "clap":
            clips = [seq.audio[int(round(s * sr / FPS)) : int(round((s + L) * sr / FPS))] for s, L in windows]
            out["clap_audio"] = ex.clap.embed_audio(clips, sr)
            out["clap_text"] = ex.clap.embed_text([_window_text(seq.words, s, L, FPS) for s, L in windows])
    return out


def _check_same(path, new, hint):
    """Refuse to mix runs: ``path`` (JSON) must hold ``new`` if it exists."""
    if os.path.exists(path):
        with open(path) as fh:
            old = json.load(fh)
        if old != new:
            raise DataError(f"{os.path.dirname(path)} was prepared with a different {hint}; use a new --out directory")


def configure(cfg, root: str, *, features=(), hubert_model: str | None = None, hubert_backend: str | None = None,
              clap_model: str | None = None, word_vectors: str | None = None,
              smplx_model: str | None = None) -> tuple[Beat2DataConfig, PrepareConfig]:
    """A ``configs/prepare.py`` config with ``magjax prepare``'s options applied: the data ``root``, extra
    feature groups (``"hubert,clap"`` items, added to the config's), and the model paths given."""
    cfg = ml_collections.ConfigDict(cfg.to_dict())
    cfg.data.root = root
    extra = [f.strip() for item in features for f in item.split(",") if f.strip()]
    cfg.prepare.features = tuple(dict.fromkeys(tuple(cfg.prepare.features) + tuple(extra)))
    for key, value in (("hubert_model", hubert_model), ("hubert_backend", hubert_backend), ("clap_model", clap_model),
                       ("word_vectors", word_vectors)):
        if value:
            cfg.prepare[key] = value
    if smplx_model:
        cfg.data.smplx_model = smplx_model
    return to_dataclass(Beat2DataConfig, cfg.data), to_dataclass(PrepareConfig, cfg.prepare)


def prepare(data: Beat2DataConfig, cfg: PrepareConfig, out: str, *, progress: bool = True) -> dict:
    """Write or extend the feature cache ``out``; returns its manifest. Four phases: the selection (which
    sequences, checked against what ``out`` already holds), the features' provenance and the vocabulary, each
    sequence's features into ``out/staging`` (resumable: finished sequences are skipped), and the splits'
    memory-mapped arrays with the manifest."""
    corpus = Beat2Corpus.from_config(data)
    split_ids, selection = _select(corpus, data, cfg)
    staging = os.path.join(out, "staging")
    os.makedirs(staging, exist_ok=True)
    _check_same(os.path.join(staging, "_selection.json"), selection, "data selection (root, speakers, splits or windows)")
    save_json(os.path.join(staging, "_selection.json"), selection)
    ex = _Extractors(cfg, data)
    provenance = _provenance(staging, cfg, ex, out)
    vocab = _vocabulary(corpus, split_ids, cfg, provenance, out)
    _stage_sequences(corpus, data, cfg, split_ids, staging, ex, vocab, progress)
    return _write_manifest(out, staging, data, cfg, corpus, split_ids, selection, provenance, vocab)


def _select(corpus, data: Beat2DataConfig, cfg: PrepareConfig) -> tuple[dict, dict]:
    """(sequence ids per split, the selection record the cache keeps)."""
    speakers = data.speakers or None
    split_ids = {"train": corpus.ids(data.train_splits(), speakers), "val": corpus.ids("val", speakers),
                 "test": corpus.ids("test", speakers)}
    split_ids = {k: v for k, v in split_ids.items() if v}
    if "train" not in split_ids:
        raise DataError(f"{data.root}: no training sequences for speakers {list(data.speakers) or 'all'}")
    selection = {
        "root": os.path.abspath(data.root), "speakers": list(data.speakers), "additional": data.additional,
        "fps": data.fps, "sample_rate": data.sample_rate, "window": cfg.window, "stride": cfg.stride,
        "splits": split_ids,
    }
    return split_ids, selection


def _provenance(staging: str, cfg: PrepareConfig, ex: _Extractors, out: str) -> dict:
    """The extractor settings of every feature group, old and new; a group extracted with other settings is refused."""
    path = os.path.join(staging, "_features.json")
    provenance = {}
    if os.path.exists(path):
        with open(path) as fh:
            provenance = json.load(fh)
    for group in cfg.features:
        new = ex.provenance(group)
        if group in provenance and provenance[group] != new:
            raise DataError(
                f"{out}: feature {group!r} was extracted with other settings ({provenance[group]}); use a new --out directory"
            )
        provenance[group] = new
    save_json(path, provenance)
    return provenance


def _vocabulary(corpus, split_ids: dict, cfg: PrepareConfig, provenance: dict, out: str):
    """The training split's vocabulary (written to ``out/vocab.json``), when words are a feature."""
    if not ("word_ids" in cfg.features or cfg.word_vectors or "word_ids" in provenance):
        return None
    vocab = Vocabulary.build(seq.words or () for seq in (corpus.load(c, audio=False) for c in split_ids["train"]))
    vpath = os.path.join(out, "vocab.json")
    if os.path.exists(vpath) and Vocabulary.load(vpath) != vocab:
        raise DataError(f"{vpath} differs from the vocabulary of this training split; use a new --out directory")
    vocab.save(vpath)
    return vocab


def _stage_sequences(corpus, data: Beat2DataConfig, cfg: PrepareConfig, split_ids: dict, staging: str, ex: _Extractors,
                     vocab, progress: bool) -> None:
    """Each sequence's missing feature groups and its windows into ``staging/<id>/``."""
    speaker_set = corpus.speaker_set
    clips = [(split, c) for split in SPLIT_ORDER for c in split_ids.get(split, [])]
    groups = list(cfg.features)
    for split, clip in tqdm(clips, desc="prepare", unit="seq", disable=not progress):
        folder = os.path.join(staging, clip)
        os.makedirs(folder, exist_ok=True)
        todo = [g for g in groups if not all(os.path.exists(os.path.join(folder, f"{f}.npy")) for f in FEATURE_FIELDS[g])]
        if not todo:
            continue
        seq = corpus.load(clip)
        n = int(min(seq.num_frames / data.fps, len(seq.audio) / seq.sample_rate)) * data.fps
        if split == "test":
            windows = [(0, n)] if n > 0 else []
        else:
            windows = [(int(s), cfg.window) for s in window_starts(n, cfg.window, cfg.stride)]
        save_json(os.path.join(folder, "meta.json"), {"frames": n, "speaker": speaker_set.lookup(seq.speaker.id).index,
                                                      "windows": windows})
        if not windows:
            log.info("%s: %d frames, shorter than one window; it contributes no windows", clip, n)
        for field, value in _compute(seq, n, todo, ex, vocab, windows).items():
            save_npy(os.path.join(folder, f"{field}.npy"), value)


def _join_field(target: str, parts: list) -> None:
    """The staged arrays of one field, concatenated into the memory-mapped ``target`` (temp name, then renamed)."""
    tmp = target + ".tmp"
    arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=parts[0].dtype, shape=(sum(len(p) for p in parts),) + parts[0].shape[1:])
    row = 0
    for p in parts:
        arr[row: row + len(p)] = p
        row += len(p)
    arr.flush()
    del arr
    os.replace(tmp, target)


def _write_manifest(out: str, staging: str, data: Beat2DataConfig, cfg: PrepareConfig, corpus, split_ids: dict, selection: dict,
                    provenance: dict, vocab) -> dict:
    """Every split's fields, windows and sequences from the staged sequences, then the manifest (and word vectors)."""
    fields = [f for g in provenance for f in FEATURE_FIELDS[g]]
    manifest_path = os.path.join(out, MANIFEST)
    manifest = {}
    if os.path.exists(manifest_path):
        with open(manifest_path) as fh:
            manifest = json.load(fh)
    features = dict(manifest.get("features", {}))
    splits_info = {}
    for split, ids in split_ids.items():
        os.makedirs(os.path.join(out, split), exist_ok=True)
        metas = []
        for c in ids:
            with open(os.path.join(staging, c, "meta.json")) as fh:
                metas.append(json.load(fh))
        offsets = np.concatenate([[0], np.cumsum([m["frames"] for m in metas])]).astype(np.int64)
        seq_rows = [{"id": c, "speaker": m["speaker"], "offset": int(o), "frames": m["frames"]}
                    for c, m, o in zip(ids, metas, offsets[:-1], strict=True)]
        win = np.asarray([(i, offsets[i] + s, L) for i, m in enumerate(metas) for s, L in m["windows"]], np.int64).reshape(-1, 3)
        for field in fields:
            target = os.path.join(out, split, f"{field}.npy")
            if field in features and os.path.exists(target):
                continue
            parts = [np.load(os.path.join(staging, c, f"{field}.npy"), mmap_mode="r") for c in ids]
            _join_field(target, parts)
            group = next(g for g, fs in FEATURE_FIELDS.items() if field in fs)
            features[field] = {"kind": "window" if field in WINDOW_FIELDS else "frame", "shape": list(parts[0].shape[1:]),
                               "dtype": str(parts[0].dtype), "rate": "per window" if field in WINDOW_FIELDS else data.fps,
                               "provenance": provenance[group]}
            if group in ("motion", "face"):  # which columns of the body the part vector holds (magjax.core.parts)
                features[field]["part"] = dataclasses.asdict(PARTS[field])
        save_npy(os.path.join(out, split, "windows.npy"), win)
        save_json(os.path.join(out, split, "sequences.json"), seq_rows)
        splits_info[split] = {"sequences": len(ids), "windows": int(len(win)), "frames": int(offsets[-1])}

    old_vectors = manifest.get("word_vectors")
    manifest = {
        "format": FORMAT, "version": VERSION, "selection": selection, "fps": data.fps, "window": cfg.window,
        "stride": cfg.stride, "splits": splits_info, "features": features,
        "speakers": corpus.speaker_set.to_json(),
    }
    if vocab is not None:
        manifest["vocab"] = {"file": "vocab.json", "size": len(vocab)}
    if cfg.word_vectors:
        table, prov = load_word_vectors(cfg.word_vectors, vocab, seed=cfg.seed)
        save_npy(os.path.join(out, "word_vectors.npy"), table)
        manifest["word_vectors"] = {"file": "word_vectors.npy", "shape": list(table.shape), "provenance": prov}
    elif old_vectors is not None:
        manifest["word_vectors"] = old_vectors
    save_json(manifest_path, manifest)
    return manifest
