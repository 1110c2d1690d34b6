"""Per-frame word ids from word alignments, the vocabulary, and fastText word vectors.

EMAGE's conventions (``dataloaders/build_vocab.py``, ``beat_sep_lower.py``): PAD 0, SOS 1, EOS 2, UNK 3,
then words; punctuation ``, . ? !`` is replaced by spaces; frame t (at t / fps seconds) takes the word of
the first interval with ``start <= t <= end``; a silence interval gives PAD, a word not in the
vocabulary UNK, a frame outside every interval UNK. Without a transcript every frame is PAD. Words are
lower-cased here (EMAGE keeps MFA's case, which is lower case already).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Iterable, Sequence

import numpy as np

from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.readers.textgrid import WordInterval

PAD, SOS, EOS, UNK = 0, 1, 2, 3
SPECIALS = ("<pad>", "<sos>", "<eos>", "<unk>")
_PUNCT = re.compile(r"[,.?!]")


def normalise_word(word: str) -> str:
    """Lower case, punctuation to spaces, trimmed: the form the vocabulary keys on."""
    return _PUNCT.sub(" ", word).strip().lower()


@dataclasses.dataclass(frozen=True)
class Vocabulary:
    """Word <-> id table; ids 0-3 are PAD, SOS, EOS, UNK."""

    words: tuple[str, ...]  # index = id

    @classmethod
    def build(cls, transcripts: Iterable[Sequence[WordInterval]]) -> Vocabulary:
        """Words in order of first appearance over ``transcripts`` (give them in a fixed order)."""
        seen: dict[str, None] = {}
        for words in transcripts:
            for w in words:
                for token in normalise_word(w.word).split():
                    seen.setdefault(token, None)
        return cls(SPECIALS + tuple(w for w in seen if w not in SPECIALS))

    def __len__(self) -> int:
        return len(self.words)

    def id(self, word: str) -> int:
        """The id of ``word`` (normalised), or UNK."""
        return self._index.get(normalise_word(word), UNK)

    @property
    def _index(self) -> dict[str, int]:
        cache = self.__dict__.get("_cached_index")
        if cache is None:
            cache = {w: i for i, w in enumerate(self.words)}
            object.__setattr__(self, "_cached_index", cache)
        return cache

    def save(self, path: str) -> None:
        """Write the vocabulary as JSON (through a temporary file)."""
        tmp = f"{path}.tmp"
        with open(tmp, "w") as fh:
            json.dump({"specials": list(SPECIALS), "words": list(self.words)}, fh)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str) -> Vocabulary:
        """Read a vocabulary written by ``save``; DataError naming the file when it is not one."""
        try:
            with open(path) as fh:
                raw = json.load(fh)
            words = tuple(raw["words"])
        except (OSError, ValueError, KeyError) as exc:
            raise DataError(f"{path}: cannot read the vocabulary ({exc}); re-run magjax prepare") from None
        if words[:4] != SPECIALS:
            raise DataError(f"{path}: vocabulary must start with {SPECIALS}")
        return cls(words)


def word_ids_per_frame(words: Sequence[WordInterval] | None, n_frames: int, vocab: Vocabulary, fps: int = FPS,
                       start: int = 0) -> np.ndarray:
    """[T] int32 word id of each motion frame ``start .. start + n_frames - 1`` (see the module docstring for
    the rule; a frame's id depends on its time only, so a chunk's ids equal the whole sequence's slice)."""
    if words is None:
        return np.full(n_frames, PAD, np.int32)
    ids = np.full(n_frames, UNK, np.int32)
    assigned = np.zeros(n_frames, bool)
    t = (start + np.arange(n_frames)) / fps
    t0, t1 = (t[0], t[-1]) if n_frames else (0.0, -1.0)
    for w in words:  # the first interval containing t wins, as in EMAGE's linear scan
        if w.end < t0 or w.start > t1:
            continue
        hit = (~assigned) & (t >= w.start) & (t <= w.end)
        if not hit.any():
            continue
        token = normalise_word(w.word)
        ids[hit] = PAD if not token else vocab.id(token.split()[0])
        assigned |= hit
    return ids


def load_word_vectors(path: str, vocab: Vocabulary, *, seed: int = 0) -> tuple[np.ndarray, dict]:
    """A [V, D] float32 matrix of word vectors for ``vocab`` from a fastText ``.bin`` or a ``.vec`` file.

    ``.bin`` models give vectors for every word (subword n-grams cover out-of-vocabulary words); ``.vec``
    files give the listed words, and missing words (and the four specials, as in EMAGE) get
    N(0, 1/sqrt(D)) draws seeded by ``seed``. Returns the matrix and a provenance dict.
    """
    if not os.path.exists(path):
        raise DataError(f"word vectors not found: {path}; pass a fastText .bin (cc.en.300.bin) or .vec file")
    rng = np.random.default_rng(seed)
    missing = 0
    if path.endswith(".bin"):
        try:
            import fasttext
        except ImportError:
            raise DataError("reading fastText .bin files needs the fasttext-numpy2 package: pip install 'magjax[text]'") from None
        try:
            model = fasttext.load_model(path)
        except ValueError as exc:
            raise DataError(f"{path}: not a fastText model ({exc})") from None
        dim = model.get_dimension()
        table = np.stack([model.get_word_vector(w) for w in vocab.words]).astype(np.float32)
    elif path.endswith(".vec") or path.endswith(".txt"):
        wanted = {w: i for i, w in enumerate(vocab.words)}
        table, dim = None, None
        with open(path, encoding="utf-8", errors="replace") as fh:
            header = fh.readline().split()
            if len(header) != 2 or not all(h.isdigit() for h in header):
                raise DataError(f"{path}: a .vec file starts with a 'N D' header line, got {' '.join(header[:4])!r}")
            dim = int(header[1])
            table = np.full((len(vocab), dim), np.nan, np.float32)
            for lineno, line in enumerate(fh, start=2):
                parts = line.rstrip().split(" ")
                i = wanted.get(parts[0])
                if i is None:
                    continue
                if len(parts) != dim + 1:
                    raise DataError(f"{path}:{lineno}: expected {dim} values for {parts[0]!r}, got {len(parts) - 1}")
                table[i] = np.asarray(parts[1:], np.float32)
        holes = np.isnan(table[:, 0])
        missing = int(holes[len(SPECIALS):].sum())
        table[holes] = rng.normal(scale=1 / np.sqrt(dim), size=(int(holes.sum()), dim))
    else:
        raise DataError(f"{path}: word vectors must be a fastText .bin or a .vec text file")
    table[: len(SPECIALS)] = rng.normal(scale=1 / np.sqrt(dim), size=(len(SPECIALS), dim))
    return table, {"path": os.path.abspath(path), "dim": int(dim), "missing_words": missing}
