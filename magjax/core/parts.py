"""Body parts as data: ``PartSpec`` (a part's joints, whether it holds the root translation and the foot
contact, and how many of the face's expression coefficients), the named parts and splits a config can use,
and the column maps between part vectors and the full body.

The full-body layout (``FULL_DIM`` = 437 columns per frame): the rot6d of the 55 SMPL-X joints (6 per joint,
joint-major, columns 0-329), the root translation (330-332), the foot contact of joints 7, 8, 10, 11
(333-336) and BEAT2's 100 FLAME expression coefficients (337-436). A part vector is the rot6d of its joints
(ascending), then the translation, the contact and its first ``expressions`` coefficients, each if it holds
them: ``PartSpec.columns`` are its columns in the full layout.

=======  =====================================================  =====
part     content                                                dims
=======  =====================================================  =====
upper    13 joints (3, 6, 9, 12-21)                             78
hands    30 joints (25-54)                                      180
lower    9 joints (0, 1, 2, 4, 5, 7, 8, 10, 11) + trans + contact  61
torso    5 joints (3, 6, 9, 12, 15: spine, neck, head)          30
arms     8 joints (13, 14, 16-21: collars to wrists)            48
body     upper's and lower's 22 joints + trans + contact        139
face     the jaw (22) + 100 expression coefficients (EMAGE's)   106
=======  =====================================================  =====

``SPLITS`` names whole splits: ``emage`` (upper, hands, lower: EMAGE's and the paper's), ``two`` (body,
hands), ``four`` (torso, arms, hands, lower), ``emage_face`` (EMAGE's three and the face). A config may define parts of its own
(``MTAVAEConfig.extra_parts``). Nothing here imports jax.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from magjax.core.conventions import NUM_JOINTS

ROT6D_DIM = 6 * NUM_JOINTS
TRANS_COLUMNS = tuple(range(ROT6D_DIM, ROT6D_DIM + 3))
CONTACT_COLUMNS = tuple(range(ROT6D_DIM + 3, ROT6D_DIM + 7))
EXPRESSION_DIM = 100  # BEAT2's FLAME expression coefficients per frame
EXPRESSION_COLUMNS = tuple(range(ROT6D_DIM + 7, ROT6D_DIM + 7 + EXPRESSION_DIM))
FULL_DIM = ROT6D_DIM + 7 + EXPRESSION_DIM


@dataclasses.dataclass(frozen=True)
class PartSpec:
    """One part: ``name``, ``joints`` (SMPL-X joint indices, kept ascending), ``translation`` (the part vector
    carries the root translation, 3 channels), ``contact`` (the foot contact, 4 channels) and ``expressions``
    (the first N of the face's expression coefficients, 0-100)."""

    name: str
    joints: tuple[int, ...]
    translation: bool = False
    contact: bool = False
    expressions: int = 0

    def __post_init__(self):
        joints = tuple(sorted(int(j) for j in self.joints))
        object.__setattr__(self, "joints", joints)
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"part name {self.name!r}: use letters, digits and '_'")
        if not 0 <= self.expressions <= EXPRESSION_DIM:
            raise ValueError(f"part {self.name!r}: expressions must be 0-{EXPRESSION_DIM} coefficients, got {self.expressions}")
        if not joints:
            raise ValueError(f"part {self.name!r} has no joints")
        if len(set(joints)) != len(joints) or not 0 <= joints[0] <= joints[-1] < NUM_JOINTS:
            raise ValueError(f"part {self.name!r}: joints must be distinct SMPL-X joints 0-{NUM_JOINTS - 1}, got {list(joints)}")

    @property
    def rot_dim(self) -> int:
        """Channels of its joints' rot6d (the first of the vector)."""
        return 6 * len(self.joints)

    @property
    def dim(self) -> int:
        """Width of the part vector."""
        return self.rot_dim + 3 * self.translation + 4 * self.contact + self.expressions

    @property
    def columns(self) -> np.ndarray:
        """[dim] int: the part vector's columns in the full-body layout."""
        rot = (6 * np.asarray(self.joints, np.int64)[:, None] + np.arange(6)).ravel()
        extra = (TRANS_COLUMNS if self.translation else ()) + (CONTACT_COLUMNS if self.contact else ()) \
            + EXPRESSION_COLUMNS[: self.expressions]
        return np.concatenate([rot, np.asarray(extra, np.int64)]).astype(np.int64)


_UPPER = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
_HANDS = tuple(range(25, 55))
_LOWER = (0, 1, 2, 4, 5, 7, 8, 10, 11)

#: The named parts (EMAGE's masks ``beat_smplx_upper/hands/lower`` first).
PARTS: dict[str, PartSpec] = {p.name: p for p in (
    PartSpec("upper", _UPPER),
    PartSpec("hands", _HANDS),
    PartSpec("lower", _LOWER, translation=True, contact=True),
    PartSpec("torso", (3, 6, 9, 12, 15)),
    PartSpec("arms", (13, 14, 16, 17, 18, 19, 20, 21)),
    PartSpec("body", _UPPER + _LOWER, translation=True, contact=True),
    PartSpec("face", (22,), expressions=EXPRESSION_DIM),
)}

#: Named splits of the body into parts, in the order a token concatenates their latents.
SPLITS: dict[str, tuple[str, ...]] = {
    "emage": ("upper", "hands", "lower"),
    "two": ("body", "hands"),
    "four": ("torso", "arms", "hands", "lower"),
    "emage_face": ("upper", "hands", "lower", "face"),
}

#: EMAGE's three parts: what ``magjax prepare`` stores and the paper's model splits the body into.
EMAGE_PARTS: tuple[PartSpec, ...] = tuple(PARTS[n] for n in SPLITS["emage"])


def as_spec(item: str | PartSpec | Mapping, extra: Mapping[str, PartSpec] | None = None) -> PartSpec:
    """A ``PartSpec`` from a spec, a mapping of its fields, or a name (``extra``'s, else ``PARTS``')."""
    if isinstance(item, PartSpec):
        return item
    if isinstance(item, Mapping):
        unknown = sorted(set(item) - {f.name for f in dataclasses.fields(PartSpec)})
        if unknown or "name" not in item or "joints" not in item:
            raise ValueError(f"a part is name, joints[, translation, contact]; got fields {sorted(item)}")
        return PartSpec(**{**item, "joints": tuple(item["joints"])})
    known = {**PARTS, **(extra or {})}
    if item not in known:
        raise ValueError(f"unknown part {item!r}; the parts are {', '.join(known)} (or define one in extra_parts)")
    return known[item]


def check_split(specs: Sequence[PartSpec]) -> tuple[PartSpec, ...]:
    """``specs`` as a tuple, checked as one split: distinct names, no joint in two parts, the translation and
    the contact in at most one part each; else a ``ValueError`` naming the parts."""
    specs = tuple(specs)
    if not specs:
        raise ValueError("a split needs at least one part")
    names = [p.name for p in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"parts {names}: a name is given twice")
    seen: dict[int, str] = {}
    for p in specs:
        for j in p.joints:
            if j in seen:
                raise ValueError(f"joint {j} is in both part {seen[j]!r} and part {p.name!r}")
            seen[j] = p.name
    for flag in ("translation", "contact", "expressions"):
        holders = [p.name for p in specs if getattr(p, flag)]
        if len(holders) > 1:
            raise ValueError(f"parts {holders} all hold the {flag}: one part may")
    return specs


def holder(specs: Iterable[PartSpec], flag: str) -> PartSpec | None:
    """The part holding the ``translation``, the ``contact`` or the ``expressions`` (None when no part does)."""
    return next((p for p in specs if getattr(p, flag)), None)


def gather_index(have: Sequence[PartSpec], want: PartSpec) -> tuple[tuple[str, ...], np.ndarray]:
    """How to build ``want``'s vector from stored part vectors ``have``: (the stored parts it reads, in order;
    [want.dim] indices into their vectors concatenated in that order). A column of ``want`` that no stored
    part holds is a ``ValueError`` naming it."""
    where = {}  # full-layout column -> (stored part, column in its vector)
    for p in have:
        for k, c in enumerate(p.columns):
            where[int(c)] = (p.name, k)
    cols = want.columns
    missing = [int(c) for c in cols if int(c) not in where]
    if missing:
        what = "the translation" if missing[0] in TRANS_COLUMNS else "the contact" if missing[0] in CONTACT_COLUMNS \
            else "the expressions" if missing[0] in EXPRESSION_COLUMNS else f"joint {missing[0] // 6}"
        raise ValueError(f"part {want.name!r} needs {what}, which the stored parts ({', '.join(p.name for p in have)}) lack")
    used = tuple(dict.fromkeys(where[int(c)][0] for c in cols))
    offset, start = {}, 0
    dims = {p.name: p.dim for p in have}
    for name in used:
        offset[name], start = start, start + dims[name]
    return used, np.asarray([offset[where[int(c)][0]] + where[int(c)][1] for c in cols], np.int64)


def regroup(arrays: Mapping[str, np.ndarray], have: Sequence[PartSpec], want: Sequence[PartSpec]) -> dict[str, np.ndarray]:
    """Part vectors ``{name: [..., P]}`` of the split ``have`` as those of ``want`` (numpy; every column of
    ``want`` must be in ``have``: ``gather_index``)."""
    out = {}
    for w in want:
        used, index = gather_index(have, w)
        out[w.name] = np.concatenate([np.asarray(arrays[n]) for n in used], axis=-1)[..., index]
    return out
