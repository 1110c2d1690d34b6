"""The feature cache written by ``magjax prepare``: memory-mappable ``.npy`` arrays plus a manifest.

Layout of a cache directory::

    manifest.json                 what is here: selection, windows, features (shape, dtype, rate, provenance)
    vocab.json                    word ids (when word_ids were prepared)
    word_vectors.npy              [V, D] fastText vectors for the vocabulary (when asked for)
    staging/<clip>/<field>.npy    per-sequence results; finished sequences survive an interruption
    <split>/<field>.npy           per-frame features of all sequences of the split, concatenated [F, ...]
    <split>/<field>.npy           per-window features (CLAP embeddings) [N, D]
    <split>/windows.npy           [N, 3] int64: sequence row, first frame (row of the frame arrays), length
    <split>/sequences.json        one entry per sequence: id, speaker index, first frame, frames

Every file is written to a temporary name and renamed, so a file that exists is complete. No pickles.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable

import numpy as np

from magjax.core.errors import DataError
from magjax.core.parts import PARTS, PartSpec, as_spec, gather_index
from magjax.features.text import Vocabulary

FORMAT = "magjax-feature-cache"
VERSION = 1
MANIFEST = "manifest.json"

#: How to add each feature to a cache (named in the error when a consumer needs a missing one).
ADD_COMMAND = {
    "motion": "--features motion", "upper": "--features motion", "hands": "--features motion", "lower": "--features motion",
    "face": "--features face",
    "mfcc": "--features mfcc", "onset_amp": "--features onset_amp", "word_ids": "--features word_ids",
    "hubert": "--features hubert --hubert-model DIR",
    "clap_audio": "--features clap --clap-model DIR", "clap_text": "--features clap --clap-model DIR",
    "word_vectors": "--word-vectors FILE.bin|.vec",
}


def save_npy(path: str, array: np.ndarray) -> None:
    """np.save, atomically (temporary name, then rename)."""
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array), allow_pickle=False)
    os.replace(tmp, path)


def save_json(path: str, obj) -> None:
    """Write ``obj`` as JSON through a temporary file and a rename: never half-written."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=1)
    os.replace(tmp, path)


class FeatureCache:
    """Read side of a cache. ``FeatureCache(path).require([...])`` checks features before use."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.fspath(path)
        manifest = os.path.join(self.path, MANIFEST)
        if not os.path.exists(manifest):
            raise DataError(f"no feature cache at {self.path} (missing {MANIFEST}); make one with: magjax prepare --data DIR --out "
                            f"{self.path}")
        try:
            with open(manifest) as fh:
                self.manifest = json.load(fh)
        except ValueError as exc:
            raise DataError(f"{manifest}: corrupt manifest ({exc}); re-run magjax prepare") from None
        if self.manifest.get("format") != FORMAT:
            raise DataError(f"{manifest}: not a magjax feature cache")
        if self.manifest.get("version") != VERSION:
            raise DataError(f"{manifest}: cache version {self.manifest.get('version')}, this magjax reads {VERSION}; re-run magjax prepare")
        self._memmaps: dict[tuple[str, str], np.ndarray] = {}

    @property
    def features(self) -> dict:
        """The manifest's features: {name: {kind, dim, ...}}."""
        return self.manifest["features"]

    @property
    def splits(self) -> tuple[str, ...]:
        """The splits the cache holds (train, val, test)."""
        return tuple(self.manifest["splits"])

    @property
    def window(self) -> int:
        """Frames per training window."""
        return int(self.manifest["window"])

    def stored_parts(self) -> tuple[PartSpec, ...]:
        """The part vectors stored here (``magjax prepare --features motion``: EMAGE's three), as ``PartSpec``."""
        out = []
        for name, info in self.features.items():
            if "part" in info:
                out.append(as_spec(info["part"]))
            elif name in ("upper", "hands", "lower"):  # caches written before their entries named their columns
                out.append(PARTS[name])
        return tuple(out)

    def part_source(self, part: PartSpec) -> tuple[tuple[str, ...], np.ndarray | None]:
        """How to read ``part``'s vectors here: (the stored fields to read, [part.dim] indices into them side by
        side, or None when ``part`` is stored as it is). A part the stored ones do not cover is a DataError."""
        stored = self.stored_parts()
        if part in stored:
            return (part.name,), None
        if not stored:
            self.require(["motion"])
        try:
            return gather_index(stored, part)
        except ValueError as exc:
            held = {int(c) for p in stored for c in p.columns}
            lacks = {int(c) for c in part.columns} - held
            add = " (add them with: magjax prepare ... --features face)" if lacks & {int(c) for c in PARTS["face"].columns} else ""
            raise DataError(f"feature cache {self.path}: {exc}{add}") from None

    def require(self, names: Iterable[str | PartSpec], split: str | None = None) -> None:
        """Raise a DataError naming each missing feature and the command that adds it (a ``PartSpec``: the
        stored parts must hold its columns, ``part_source``)."""
        names = list(names)
        for part in [n for n in names if isinstance(n, PartSpec)]:
            self.part_source(part)
        names = [n for n in names if not isinstance(n, PartSpec)]
        missing = [n for n in names if n not in self.features and not (n == "word_vectors" and "word_vectors" in self.manifest)]
        if missing:
            src = self.manifest["selection"]["root"]
            how = " ".join(dict.fromkeys(ADD_COMMAND.get(n, "") for n in missing))
            raise DataError(
                f"feature cache {self.path} lacks {', '.join(missing)}; add with: magjax prepare --data {src} --out {self.path} {how}"
            )
        if split is not None and split not in self.splits:
            raise DataError(f"feature cache {self.path} has no split {split!r} (has: {', '.join(self.splits)})")

    def array(self, split: str, name: str) -> np.ndarray:
        """A feature of a split as a read-only memory map ([F, ...] per frame or [N, D] per window)."""
        self.require([name], split)
        key = (split, name)
        if key not in self._memmaps:
            path = os.path.join(self.path, split, f"{name}.npy")
            try:
                self._memmaps[key] = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise DataError(f"{path}: unreadable ({exc}); re-run magjax prepare") from None
        return self._memmaps[key]

    def windows(self, split: str) -> np.ndarray:
        """[N, 3] int64 rows: sequence row, first frame, length."""
        self.require([], split)
        return np.load(os.path.join(self.path, split, "windows.npy"), allow_pickle=False)

    def sequences(self, split: str) -> list[dict]:
        """The sequences of ``split``: their ids, speakers, frame counts and offsets into the arrays."""
        self.require([], split)
        with open(os.path.join(self.path, split, "sequences.json")) as fh:
            return json.load(fh)

    def vocab(self):
        """The word vocabulary of ``word_ids`` (DataError when the cache has none)."""
        self.require(["word_ids"])
        return Vocabulary.load(os.path.join(self.path, "vocab.json"))

    def word_vectors(self) -> np.ndarray:
        """The vocabulary's word vectors [vocab_size, dim] (DataError when the cache has none)."""
        self.require(["word_vectors"])
        return np.load(os.path.join(self.path, "word_vectors.npy"), allow_pickle=False)

    def kind(self, name: str) -> str:
        """How feature ``name`` is stored (its manifest ``kind``)."""
        return self.features[name]["kind"]
