"""Speaker sets: BEAT2's 25 English speakers with EMAGE's id -> index mapping, or a corpus's own set.

A corpus root may hold ``speakers.json`` (written by ``magjax make-data`` and the SHOW converter)::

    {"num_speakers": 25, "speakers": [{"id": 2, "name": "scott", "index": 1}, ...]}

Without it, the BEAT2 English table below applies.
"""

from __future__ import annotations

import dataclasses
import json
import os

from magjax.core.errors import DataError

#: BEAT2 English speakers (id -> name as in the file ids, e.g. ``2_scott_0_1_1``).
BEAT2_SPEAKER_NAMES: dict[int, str] = {
    1: "wayne", 2: "scott", 3: "solomon", 4: "lawrence", 5: "stewart", 6: "carla", 7: "sophie",
    9: "miranda", 10: "kieks", 11: "nidal", 12: "zhao", 13: "lu", 15: "carlos", 16: "jorge",
    17: "itoi", 18: "daiki", 20: "li", 21: "ayana", 22: "luqi", 23: "hailing", 24: "kexin",
    25: "goto", 27: "yingqing", 28: "tiffnay", 30: "katya",
}


def emage_speaker_index(speaker_id: int) -> int:
    """EMAGE's ``idmapping`` (OLD ``beat_sep_lower.py``): BEAT2 ids to 0..24.

    ids 1-7 -> 0-6, 30 -> 7, 9-13 -> 8-12, 28 -> 13, 15-18 -> 14-17, 27 -> 18, 20-25 -> 19-24.
    """
    if speaker_id not in BEAT2_SPEAKER_NAMES:
        raise DataError(
            f"unknown BEAT2 speaker id {speaker_id}; BEAT2 English speakers are {sorted(BEAT2_SPEAKER_NAMES)}"
        )
    return {30: 8, 28: 14, 27: 19}.get(speaker_id, speaker_id) - 1


@dataclasses.dataclass(frozen=True)
class Speaker:
    """A speaker: BEAT2's id, name and the row of the speaker embedding (``index``)."""

    id: int
    name: str
    index: int  # row of the speaker embedding


@dataclasses.dataclass(frozen=True)
class SpeakerSet:
    """The speakers a model knows: ``index`` is the speaker-embedding row, ``num_speakers`` its size."""

    speakers: tuple[Speaker, ...]
    num_speakers: int

    def __post_init__(self):
        indices = [s.index for s in self.speakers]
        if len(set(indices)) != len(indices) or any(not 0 <= i < self.num_speakers for i in indices):
            raise DataError(f"speaker indices must be distinct and in [0, {self.num_speakers}), got {indices}")

    @classmethod
    def beat2(cls) -> SpeakerSet:
        """BEAT2's 25 speakers with EMAGE's embedding rows."""
        return cls(
            tuple(Speaker(i, n, emage_speaker_index(i)) for i, n in sorted(BEAT2_SPEAKER_NAMES.items())),
            num_speakers=25,
        )

    @classmethod
    def for_root(cls, root: str | os.PathLike) -> SpeakerSet:
        """``<root>/speakers.json`` if present, else BEAT2's table."""
        path = os.path.join(os.fspath(root), "speakers.json")
        if not os.path.exists(path):
            return cls.beat2()
        try:
            with open(path) as fh:
                raw = json.load(fh)
            return cls.from_json(raw)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DataError(f"{path}: malformed speakers.json ({exc}); see magjax/readers/speakers.py for the format") from None

    @classmethod
    def from_json(cls, raw: dict) -> SpeakerSet:
        """The set from its JSON form (``to_json``)."""
        return cls(tuple(Speaker(int(s["id"]), str(s["name"]), int(s["index"])) for s in raw["speakers"]), int(raw["num_speakers"]))

    def to_json(self) -> dict:
        """The set as JSON-ready data: ``num_speakers`` and each speaker's id, name, index."""
        return {"num_speakers": self.num_speakers, "speakers": [dataclasses.asdict(s) for s in self.speakers]}

    def lookup(self, key: int | str) -> Speaker:
        """A speaker by id (int or digit string) or by name."""
        for s in self.speakers:
            if s.id == key or s.name == key or (isinstance(key, str) and key.isdigit() and s.id == int(key)):
                return s
        known = ", ".join(f"{s.id} ({s.name})" for s in self.speakers)
        raise DataError(f"unknown speaker {key!r}; known speakers: {known}")
