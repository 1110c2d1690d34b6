"""Gesture hints: a motion kept where it is given (frame ranges, body parts, or both) and generated elsewhere.

A ``Hint`` holds the hint motion itself (its axis-angle poses, translation and part vectors) and, to
condition the sampler, its stage-2 tokens ([T, C], one per frame: the stage-1 encoders' means, normalised
as in training) and which of their channels are given ([T, C] bool). A token concatenates the parts'
latents (the stage-1 run's parts in order, ``code_dim`` channels each), so "the hands on frames 0-300" is the
hands' channels of tokens 0-299. Where every channel of a token is given (a temporal hint), the token enters the
masked transformer as already revealed, like a window's seed; where some are (a part hint), the token is
sampled and the chain of each diffusion step writes the given channels back
(``magjax.generation.sampling``). Windows take their hint slices through ``Hint.window``.

What comes out: a kept part on a kept frame is the hint's own pose, exactly (not the VAE's reconstruction of
it, which for a take unlike the training data can be far from it); the generated motion beside it is
turned toward the hint over the decoders' reach (``blend_weights``, ``cross_fade``: each joint slerped),
so the seams join.
``crossfade=False`` returns the decode of the sampled tokens everywhere instead (what the sampler alone
gives: for measuring it).

``make_hint`` builds one from what people say: keep these frames / parts (``keep=True``), or redo these
(``keep=False``: everything else is kept). Frames are motion frames at 30 fps, half-open ``a:b``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.core.parts import EMAGE_PARTS, EXPRESSION_DIM, PartSpec
from magjax.readers.beat2 import load_motion


@dataclasses.dataclass(frozen=True)
class Hint:
    """Attributes:
      tokens: [T, C] float32, the hint motion's stage-2 tokens.
      given: [T, C] bool, the channels kept.
      poses: [T, 165] float32 axis-angle, the hint motion's own poses (None: a hint of tokens only, whose kept
        frames come back as the VAE's decode of ``tokens``).
      trans: [T, 3] float32, its root translation (with ``poses``).
      expressions: [T, 100] float32, its expression coefficients (with ``poses``).
      parts: ``{part: [T, P]}``, its part vectors (``motion_to_parts``; with ``poses``).
      crossfade: kept parts come back as the hint's poses, joined by a cross-fade (default); False: the decode
        of the sampled tokens everywhere.
      specs: the parts the tokens hold, in order (the model's ``MotionCodec.specs``).
    """

    tokens: np.ndarray
    given: np.ndarray
    poses: np.ndarray | None = None
    trans: np.ndarray | None = None
    expressions: np.ndarray | None = None
    parts: dict | None = None
    crossfade: bool = True
    specs: tuple[PartSpec, ...] = EMAGE_PARTS

    def __post_init__(self):
        if self.tokens.shape != self.given.shape or self.tokens.ndim != 2:
            raise ValueError(f"hint tokens {self.tokens.shape} and given {self.given.shape} must both be [T, C]")
        if self.tokens.shape[1] % len(self.specs):
            raise ValueError(f"hint tokens have {self.tokens.shape[1]} channels, not a multiple of its {len(self.specs)} parts")
        n = len(self.tokens)
        if self.poses is not None and (np.shape(self.poses) != (n, 165) or np.shape(self.trans) != (n, 3)
                                       or np.shape(self.expressions) != (n, EXPRESSION_DIM) or self.parts is None):
            raise ValueError(f"a hint's poses [T, 165], trans [T, 3], expressions [T, {EXPRESSION_DIM}] and parts come together, "
                             f"T = {n} (its tokens')")

    def kept_frames(self) -> dict[str, np.ndarray]:
        """``{part: [T] bool}``: the frames on which the hint keeps all of the part's channels (parts it keeps
        nowhere left out)."""
        d = self.given.shape[1] // len(self.specs)
        out = {p.name: self.given[:, i * d: (i + 1) * d].all(-1) for i, p in enumerate(self.specs)}
        return {p: k for p, k in out.items() if k.any()}

    def __len__(self) -> int:
        return len(self.tokens)

    def window(self, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
        """Tokens [length, C] and given channels [length, C] of frames ``start .. start + length - 1``
        (nothing given past the hint's end)."""
        c = self.tokens.shape[1]
        tok, giv = np.zeros((length, c), np.float32), np.zeros((length, c), bool)
        piece = slice(max(0, start), min(len(self), start + length))
        n = max(0, piece.stop - piece.start)
        tok[piece.start - start: piece.start - start + n] = self.tokens[piece]
        giv[piece.start - start: piece.start - start + n] = self.given[piece]
        return tok, giv


def blend_weights(hint: Hint, reach: int, stride: int = 1) -> dict[str, np.ndarray]:
    """``{part: [T * stride]}`` in [0, 1] for each part the hint keeps somewhere: 1 on the frames where it
    keeps all of the part's channels, falling linearly to 0 over ``reach`` frames either side (0 from
    ``reach + 1`` frames away). The weight of the hint's own motion against the generated one."""
    n = len(hint)
    out = {}
    for part, frames in hint.kept_frames().items():
        kept = np.flatnonzero(frames)
        t = np.arange(n)
        at = np.searchsorted(kept, t)
        dist = np.minimum(np.abs(t - kept[np.clip(at - 1, 0, len(kept) - 1)]), np.abs(kept[np.clip(at, 0, len(kept) - 1)] - t))
        out[part] = np.repeat(np.clip(1.0 - dist / (reach + 1.0), 0.0, 1.0), stride).astype(np.float32)
    return out


def parse_frames(text: str, n_frames: int, flag: str = "frames") -> list[tuple[int, int]]:
    """``"0:90,300:360"`` -> [(0, 90), (300, 360)]: half-open motion-frame ranges within ``n_frames``; ``a:``
    runs to the end. Anything else is a ``DataError`` naming the range and the fix."""
    out = []
    for part in text.split(","):
        a, sep, b = part.strip().partition(":")
        try:
            lo, hi = int(a), (int(b) if b.strip() else n_frames)
        except ValueError:
            lo = hi = None
        if not sep or lo is None:
            raise DataError(f"{flag} {part.strip()!r}: give frame ranges as A:B (30 fps frames, B excluded), e.g. 0:90,300:360")
        if not 0 <= lo < hi <= n_frames:
            raise DataError(f"{flag} {lo}:{hi} is outside the motion's frames 0:{n_frames} (A < B <= {n_frames})")
        out.append((lo, hi))
    return out


def parse_parts(text: str, flag: str = "parts", known=None) -> tuple[str, ...]:
    """``"hands,lower"`` -> ("hands", "lower"); none, or one not in ``known`` (the model's parts, when given),
    is a ``DataError`` naming ``flag`` (and listing ``known``)."""
    parts = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [p for p in parts if known is not None and p not in known]
    if bad or not parts:
        listed = f"; the model's parts are {', '.join(known)}" if known is not None else ""
        raise DataError(f"{flag} {text!r}: {'unknown part ' + repr(bad[0]) if bad else 'no part named'}{listed}")
    return parts


def given_mask(n_frames: int, names, code_dim: int, frames=None, parts=None, keep: bool = True) -> np.ndarray:
    """[n_frames, len(names) * code_dim] bool for tokens holding the parts ``names`` in order: the channels of
    ``parts`` (default all) on ``frames`` (ranges, default all) when ``keep``; their complement when not
    (``--regenerate-*``: redo those, keep the rest)."""
    rows = np.zeros(n_frames, bool)
    for a, b in frames if frames is not None else [(0, n_frames)]:
        rows[a:b] = True
    names = tuple(names)
    cols = np.zeros(len(names) * code_dim, bool)
    for p in parts if parts is not None else names:
        i = names.index(p)
        cols[i * code_dim: (i + 1) * code_dim] = True
    sel = rows[:, None] & cols[None]
    return sel if keep else ~sel


def make_hint(gen, motion, n_frames: int, *, frames=None, parts=None, keep: bool = True, name: str = "the hint",
              crossfade: bool = True, parts_label: str | None = None) -> Hint:
    """The ``Hint`` of a BEAT2 ``Motion`` for a generation of ``n_frames`` frames: the motion's poses, its
    tokens (stage-1 encoders of ``gen``) and the channels given by ``frames`` / ``parts`` / ``keep``
    (``given_mask``); ``crossfade`` as in ``Hint``. The motion must have exactly ``n_frames`` frames at 30 fps
    (the audio's), and ``parts`` be the model's; else a ``DataError`` (naming ``parts`` as ``parts_label``, by
    default after ``name``)."""
    if motion.fps != FPS:
        raise DataError(f"{name}: motion at {motion.fps} fps; hints are 30-fps BEAT2 motions (resample it)")
    if motion.num_frames != n_frames:
        raise DataError(f"{name}: {motion.num_frames} frames, but the audio gives {n_frames} (30 fps); "
                        f"trim or pad the motion (or the audio) to the same length")
    codec = gen.model.codec
    if codec.stride != 1:
        raise DataError("hints need a stage-1 run with one token per frame (stride 1)")
    if parts is not None:
        parse_parts(",".join(parts), parts_label or f"{name}'s parts", codec.parts)
    given = given_mask(n_frames, codec.parts, codec.code_dim, frames, parts, keep)
    if not given.any():
        raise DataError(f"{name}: the frames and parts given keep nothing; name frames or parts to keep (or to redo)")
    own = gen.motion_parts(motion)
    tokens = gen.encode(own)[0]
    expressions = np.zeros((n_frames, EXPRESSION_DIM), np.float32)
    e = np.asarray(motion.expressions, np.float32).reshape(n_frames, -1)[:, :EXPRESSION_DIM]
    expressions[:, : e.shape[1]] = e
    return Hint(np.asarray(tokens, np.float32), given, np.asarray(motion.poses, np.float32).reshape(n_frames, 165),
                np.asarray(motion.trans, np.float32).reshape(n_frames, 3), expressions, {k: np.asarray(v[0]) for k, v in own.items()},
                crossfade, codec.specs)


def cross_fade(body, own_body, weights: dict[str, np.ndarray], specs=EMAGE_PARTS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The generated ``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) turned toward the hint's
    ``own_body`` (the same three) by ``weights`` (``blend_weights``: {part: [T]}): each joint of a part slerped
    from the generated rotation to the hint's by the part's weight on that frame (the geodesic, so a joint turns
    at an even rate across the seam however far apart the two poses are), the translation and the expression
    coefficients with the weight of the part holding them (``specs``: the parts), linearly. Weight 1 gives the
    hint's values, 0 the generated ones."""

    poses, trans, expressions = body
    own_poses, own_trans, own_expressions = own_body
    out = np.asarray(poses, np.float64).reshape(len(poses), 55, 3).copy()
    own = np.asarray(own_poses, np.float64).reshape(len(poses), 55, 3)
    tr = np.asarray(trans, np.float64).copy()
    ex = np.asarray(expressions, np.float64).copy()
    spec = {p.name: p for p in specs}
    for part, w in weights.items():
        near = np.flatnonzero(w > 0)
        if not len(near):
            continue
        joints = np.asarray(spec[part].joints)
        g = Rotation.from_rotvec(out[np.ix_(near, joints)].reshape(-1, 3))
        h = Rotation.from_rotvec(own[np.ix_(near, joints)].reshape(-1, 3))
        step = (g.inv() * h).as_rotvec() * np.repeat(w[near], len(joints))[:, None]
        out[np.ix_(near, joints)] = (g * Rotation.from_rotvec(step)).as_rotvec().reshape(len(near), len(joints), 3)
        if spec[part].translation:
            tr[near] = (1 - w[near, None]) * tr[near] + w[near, None] * np.asarray(own_trans, np.float64)[near]
        e = slice(0, spec[part].expressions)
        ex[near, e] = (1 - w[near, None]) * ex[near, e] + w[near, None] * np.asarray(own_expressions, np.float64)[near, e]
    return out.reshape(len(poses), 165).astype(np.float32), tr.astype(np.float32), ex.astype(np.float32)


def keep_exactly(hint: Hint, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) with the hint's own values where it keeps a
    part on a frame: the part's joints' axis-angles (and the translation and expression coefficients, for the
    part holding them)."""

    poses, trans, expressions = (np.array(x) for x in body)
    spec = {p.name: p for p in hint.specs}
    for part, frames in hint.kept_frames().items():
        cols = (3 * np.asarray(spec[part].joints)[:, None] + np.arange(3)).ravel()
        poses[np.ix_(frames, cols)] = hint.poses[np.ix_(frames, cols)]
        if spec[part].translation:
            trans[frames] = hint.trans[frames]
        expressions[np.ix_(frames, np.arange(spec[part].expressions))] = hint.expressions[np.ix_(frames, np.arange(spec[part].expressions))]
    return poses, trans, expressions


@dataclasses.dataclass(frozen=True)
class HintSpec:
    """A hint as text: ``motion`` (a BEAT2 npz path) and either what to keep (``frames`` "A:B,...", ``parts``
    "hands,lower"; neither = all of it) or what to redo (``regenerate_frames``, ``regenerate_parts``; the rest
    is kept). Errors name the fields as ``labels`` says (the CLI's flags: ``magjax.commands.generate``), by
    default ``hint.<field>``."""

    motion: str | None = None
    frames: str | None = None
    parts: str | None = None
    regenerate_frames: str | None = None
    regenerate_parts: str | None = None
    labels: tuple[tuple[str, str], ...] = ()  # (field, how errors name it) pairs

    def __bool__(self) -> bool:
        return any(getattr(self, f.name) is not None for f in dataclasses.fields(self) if f.name != "labels")

    def label(self, field: str) -> str:
        """How errors name ``field``."""
        return dict(self.labels).get(field, f"hint.{field}")

    def resolve(self, n_frames: int):
        """(Motion, frame ranges or None, parts or None, keep), every piece checked against ``n_frames``
        (the audio's) before a model loads; a ``DataError`` names what does not fit."""
        keep_flags, redo_flags = (self.frames, self.parts), (self.regenerate_frames, self.regenerate_parts)
        keep_names = f"{self.label('frames')}/{self.label('parts')}"
        redo_names = f"{self.label('regenerate_frames')}/{self.label('regenerate_parts')}"
        if self.motion is None:
            raise DataError(f"{keep_names}/{redo_names} need {self.label('motion')} MOTION.npz (the take to keep from)")
        if any(x is not None for x in keep_flags) and any(x is not None for x in redo_flags):
            raise DataError(f"give what to keep ({keep_names}) or what to redo ({redo_names}), not both")
        keep = not any(x is not None for x in redo_flags)
        frames_text, parts_text = keep_flags if keep else redo_flags
        field = "" if keep else "regenerate_"
        motion = load_motion(self.motion)
        if motion.num_frames != n_frames:
            raise DataError(f"{self.motion}: {motion.num_frames} frames, but the audio gives {n_frames} (30 fps); "
                            f"trim or pad the motion (or the audio) to the same length")
        frames = None if frames_text is None else parse_frames(frames_text, n_frames, self.label(f"{field}frames"))
        parts = None if parts_text is None else parse_parts(parts_text, self.label(f"{field}parts"))
        return motion, frames, parts, keep
