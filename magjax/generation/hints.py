"""Gesture hints: a motion kept where it is given (frame ranges, body parts, or both) and generated elsewhere.

A ``Hint`` holds what is kept of a motion and, to condition the sampler, its stage-2 tokens ([T, C], one per
frame: the stage-1 encoders' means, normalised as in training) and which of their channels are given
([T, C] bool). A token concatenates the parts' latents (the stage-1 run's parts in order, ``code_dim``
channels each), so "the hands on frames 0-300" is the hands' channels of tokens 0-299. Where every channel
of a token is given (a temporal hint), the token enters the masked transformer as already revealed, like a
window's seed; where some are (a part hint), the token is sampled and the chain of each diffusion step writes
the given channels back (``magjax.generation.sampling``). Windows take their hint slices through
``Hint.window``.

Nothing of what a hint regenerates reaches the output. ``make_hint`` first removes it (``kept_content``):
each part's joints on the frames where the part is not kept are slerped between the nearest kept frames
(the translation and expressions likewise, linearly), and the tokens are encoded from that, so the
encoders' receptive field sees no regenerated frame. The output is then a function of the kept frames, the
audio, the speaker and the seed alone.

How the kept motion and the generated one join (``Hint.join``, ``join_hint``):

- ``"offset"`` (default): a kept part on a kept frame is the hint's own pose, exactly (not the VAE's
  reconstruction of it, which for a take unlike the training data can be far from it); the generated frames
  next to it carry the difference between the hint's pose and the generated one at the nearest kept frame,
  and between their velocities, eased out over half a second (``offset_join``: per joint, in the rotation's
  tangent space, cubic Hermite weights), so the seam joins with no jump in pose or speed while the kept
  frames stay exact;
- ``"blend"``: the generated frames exactly as decoded, and the kept frames within half a second of them
  moved toward the generated motion the same way (``blend_join``): the seam is eased inside the kept stretch,
  whose frames further from a generated one stay exact;
- ``"cut"``: kept frames exact, generated frames as decoded (the seam is whatever the sampler and the
  decoders' context make of it);
- ``"decode"``: the decode of the sampled tokens everywhere (what the sampler alone gives: for measuring it).

Joints and channels no part of the model holds (the jaw and the eyes in EMAGE's split: joints 22-24, and the
expressions without a face part) are the hint's on the frames where every part is kept, slerped between them
elsewhere; the output carries the hint's body shape (betas).

``make_hint`` builds one from what people say: keep these frames / parts (``keep=True``), or redo these
(``keep=False``: everything else is kept). Frames are motion frames at 30 fps, half-open ``a:b``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from magjax.core.conventions import FPS, HINT_JOINS, NUM_JOINTS
from magjax.core.errors import DataError
from magjax.core.parts import EMAGE_PARTS, EXPRESSION_DIM, PartSpec
from magjax.readers.beat2 import Motion, load_motion


@dataclasses.dataclass(frozen=True)
class Hint:
    """Attributes:
      tokens: [T, C] float32, the kept motion's stage-2 tokens (0 on the channels not given).
      given: [T, C] bool, the channels kept.
      poses: [T, 165] float32 axis-angle, the kept motion (``kept_content``: the hint's poses where kept,
        interpolated between them elsewhere; None: a hint of tokens only, which comes back as the decode of
        the sampled tokens).
      trans: [T, 3] float32, its root translation (with ``poses``).
      expressions: [T, 100] float32, its expression coefficients (with ``poses``).
      parts: ``{part: [T, P]}``, its part vectors (``motion_to_parts``; with ``poses``).
      join: how kept and generated frames join: ``"offset"``, ``"cut"`` or ``"decode"`` (module docstring).
      specs: the parts the tokens hold, in order (the model's ``MotionCodec.specs``).
      betas: [300] float32, the body shape the output carries (None: BEAT2's neutral one).
    """

    tokens: np.ndarray
    given: np.ndarray
    poses: np.ndarray | None = None
    trans: np.ndarray | None = None
    expressions: np.ndarray | None = None
    parts: dict | None = None
    join: str = "offset"
    specs: tuple[PartSpec, ...] = EMAGE_PARTS
    betas: np.ndarray | None = None

    def __post_init__(self):
        if self.tokens.shape != self.given.shape or self.tokens.ndim != 2:
            raise ValueError(f"hint tokens {self.tokens.shape} and given {self.given.shape} must both be [T, C]")
        if self.tokens.shape[1] % len(self.specs):
            raise ValueError(f"hint tokens have {self.tokens.shape[1]} channels, not a multiple of its {len(self.specs)} parts")
        if self.join not in HINT_JOINS:
            raise ValueError(f"hint join {self.join!r}: one of {', '.join(HINT_JOINS)}")
        n = len(self.tokens)
        if self.poses is not None and (np.shape(self.poses) != (n, 165) or np.shape(self.trans) != (n, 3)
                                       or np.shape(self.expressions) != (n, EXPRESSION_DIM) or self.parts is None):
            raise ValueError(f"a hint's poses [T, 165], trans [T, 3], expressions [T, {EXPRESSION_DIM}] and parts come together, "
                             f"T = {n} (its tokens')")

    def kept_frames(self) -> dict[str, np.ndarray]:
        """``{part: [T] bool}``: the frames on which the hint keeps all of the part's channels (parts it keeps
        nowhere left out)."""
        return kept_frames(self.given, self.specs)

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


def kept_frames(given: np.ndarray, specs) -> dict[str, np.ndarray]:
    """``{part: [T] bool}`` of a given mask [T, C] over the parts ``specs`` (``code_dim`` = C / parts channels
    each): the frames where all of a part's channels are given; parts given nowhere left out."""
    d = given.shape[1] // len(specs)
    out = {p.name: given[:, i * d: (i + 1) * d].all(-1) for i, p in enumerate(specs)}
    return {p: k for p, k in out.items() if k.any()}


def _neighbours(known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each frame of ``known`` [T] bool (some True): the nearest known frame at or before it and at or after
    it ([T] int each; -1 where there is none)."""
    idx = np.flatnonzero(known)
    t = np.arange(len(known))
    at = np.searchsorted(idx, t, side="right") - 1
    before = np.where(at >= 0, idx[np.clip(at, 0, None)], -1)
    nxt = np.searchsorted(idx, t, side="left")
    after = np.where(nxt < len(idx), idx[np.clip(nxt, None, len(idx) - 1)], -1)
    return before, after


def fill_gaps(values: np.ndarray, known: np.ndarray, rotations: bool = False) -> np.ndarray:
    """``values`` [T, ...] with the frames not ``known`` ([T] bool) replaced by what the known frames alone
    give: interpolated between the nearest known frame either side (``rotations``: values [T, J, 3]
    axis-angle, slerped per joint; else linearly), the nearest one held before the first and after the last;
    zeros (identity rotations) when no frame is known. Known frames come back exactly. Work grows with the
    frames filled."""
    x = np.asarray(values)
    known = np.asarray(known, bool)
    out = np.zeros_like(x) if not known.any() else x.copy()
    gap = np.flatnonzero(~known)
    if not known.any() or not len(gap):
        return out
    before, after = _neighbours(known)
    lo = np.where(before[gap] >= 0, before[gap], after[gap])
    hi = np.where(after[gap] >= 0, after[gap], before[gap])
    w = np.where(hi > lo, (gap - lo) / np.maximum(hi - lo, 1), 0.0)
    a, b = x[lo].astype(np.float64), x[hi].astype(np.float64)
    if rotations:
        shape = a.shape
        r0, r1 = Rotation.from_rotvec(a.reshape(-1, 3)), Rotation.from_rotvec(b.reshape(-1, 3))
        step = (r0.inv() * r1).as_rotvec().reshape(shape) * w.reshape((-1,) + (1,) * (len(shape) - 1))
        out[gap] = (r0 * Rotation.from_rotvec(step.reshape(-1, 3))).as_rotvec().reshape(shape)
    else:
        ww = w.reshape((-1,) + (1,) * (a.ndim - 1))
        out[gap] = (1 - ww) * a + ww * b
    return out


def unheld(specs) -> tuple[np.ndarray, bool, int]:
    """What no part of ``specs`` holds: its joints (ascending SMPL-X indices), whether the root translation is
    one of them, and the first expression coefficient no part holds (``EXPRESSION_DIM`` when all are)."""
    held = {j for p in specs for j in p.joints}
    return (np.asarray([j for j in range(NUM_JOINTS) if j not in held], np.int64), not any(p.translation for p in specs),
            max([p.expressions for p in specs], default=0))


def kept_content(poses, trans, expressions, kept: dict[str, np.ndarray], specs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A motion (poses [T, 165], trans [T, 3], expressions [T, 100]) with everything it does not keep
    replaced (``fill_gaps``) by what its kept frames give: each part's joints on the frames ``kept[part]``
    ([T] bool; a part missing: kept nowhere), slerped between them elsewhere, and the translation and the
    part's expression coefficients with the part holding them; what no part holds (``unheld``) is kept on
    the frames where every part is. The result depends on the kept values alone."""
    n = len(poses)
    p = np.asarray(poses, np.float32).reshape(n, NUM_JOINTS, 3).copy()
    tr, ex = np.asarray(trans, np.float32).copy(), np.asarray(expressions, np.float32).copy()
    none = np.zeros(n, bool)
    every = np.logical_and.reduce([kept.get(s.name, none) for s in specs])
    joints, free_trans, first_free_expression = unheld(specs)
    for spec in specs:
        k = kept.get(spec.name, none)
        p[:, list(spec.joints)] = fill_gaps(p[:, list(spec.joints)], k, rotations=True)
        if spec.translation:
            tr = fill_gaps(tr, k)
        if spec.expressions:
            ex[:, : spec.expressions] = fill_gaps(ex[:, : spec.expressions], k)
    if len(joints):
        p[:, joints] = fill_gaps(p[:, joints], every, rotations=True)
    if free_trans:
        tr = fill_gaps(tr, every)
    ex[:, first_free_expression:] = fill_gaps(ex[:, first_free_expression:], every)
    return p.reshape(n, 165), tr, ex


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
              join: str = "offset", parts_label: str | None = None) -> Hint:
    """The ``Hint`` of a BEAT2 ``Motion`` for a generation of ``n_frames`` frames: the channels given by
    ``frames`` / ``parts`` / ``keep`` (``given_mask``), the motion with what they do not keep removed
    (``kept_content``), its tokens (stage-1 encoders of ``gen``, on that motion) and its body shape; ``join``
    as in ``Hint``. The motion must have exactly ``n_frames`` frames at 30 fps (the audio's), and ``parts``
    be the model's; else a ``DataError`` (naming ``parts`` as ``parts_label``, by default after ``name``)."""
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
    expressions = np.zeros((n_frames, EXPRESSION_DIM), np.float32)
    e = np.asarray(motion.expressions, np.float32).reshape(n_frames, -1)[:, :EXPRESSION_DIM]
    expressions[:, : e.shape[1]] = e
    poses, trans, expressions = kept_content(np.asarray(motion.poses, np.float32).reshape(n_frames, 165),
                                             np.asarray(motion.trans, np.float32).reshape(n_frames, 3), expressions,
                                             kept_frames(given, codec.specs), codec.specs)
    betas = np.asarray(motion.betas, np.float32).reshape(-1)
    own = gen.motion_parts(Motion(poses, trans, betas, expressions, FPS))
    tokens = np.where(given, np.asarray(gen.encode(own)[0], np.float32), np.float32(0))
    return Hint(tokens, given, poses, trans, expressions, {k: np.asarray(v[0]) for k, v in own.items()}, join, codec.specs, betas)


#: frames over which ``offset_join`` eases the difference at a seam out (half a second)
OFFSET_FRAMES = 15


def _hermite(d: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cubic Hermite weights of a seam's offset and of its slope at ``d`` frames from the kept frame over
    ``length``: (1 -> 0 with zero slope at both ends; 0 with slope 1 at ``d`` = 0, 0 with zero slope at
    ``length``); both 0 from ``length`` on."""
    u = np.clip(d / length, 0.0, 1.0)
    return 2 * u ** 3 - 3 * u ** 2 + 1, (u ** 3 - 2 * u ** 2 + u) * length


def _seam_offsets(gen: np.ndarray, own: np.ndarray, kept: np.ndarray, k: np.ndarray, out: int, rotations: bool):
    """At kept frames ``k`` [m] whose gap lies in direction ``out`` (+1: after them, -1: before): the hint's
    difference from the generated values ([m, ...]; rotations [T, J, 3]: ``Log(R_gen^-1 R_hint)``) and the
    difference of their velocities leaving the kept frame (the hint's into ``k``, continued; 0 where the
    frame before ``k`` is not kept)."""
    prev = np.clip(k - out, 0, len(kept) - 1)
    has_prev = kept[prev] & (k - out >= 0) & (k - out < len(kept))
    if rotations:
        def log(a, b):
            shape = a.shape
            return (Rotation.from_rotvec(a.reshape(-1, 3)).inv() * Rotation.from_rotvec(b.reshape(-1, 3))).as_rotvec().reshape(shape)
        delta, v_own, v_gen = log(gen[k], own[k]), log(own[prev], own[k]), log(gen[k], gen[k + out])
    else:
        delta, v_own, v_gen = own[k] - gen[k], own[k] - own[prev], gen[k + out] - gen[k]
    mask = has_prev.reshape((-1,) + (1,) * (delta.ndim - 1))
    return delta, np.where(mask, v_own - v_gen, 0.0)


def offset_join(hint: Hint, body, length: int = OFFSET_FRAMES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The generated ``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) on the frames a part is
    not kept, moved so that it leaves each kept frame where the hint is and as fast as the hint was moving:
    at ``d`` frames from the nearest kept frame either side it carries the difference there (per joint
    ``delta = Log(R_gen(k)^-1 R_hint(k))``, applied as ``R_gen(t) Exp(offset)``; the translation and the part's
    expressions additively) and the difference of the two velocities times ``d``, both eased out by cubic
    Hermite weights over ``length`` frames, or over the gap when it is shorter (the two sides' offsets then
    add up to each side's at its end). Only the hint's kept frames are read; kept frames are left as they
    are (``keep_exactly`` sets them). Work grows with the frames within ``length`` of a kept frame."""
    own = (hint.poses, hint.trans, hint.expressions)
    return _offset(hint.kept_frames(), own, body, hint.specs, length)


def blend_join(hint: Hint, body, length: int = OFFSET_FRAMES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) on the frames the hint does not keep, and
    the hint's kept motion elsewhere with its frames within ``length`` of a generated one moved toward the
    generated motion as ``offset_join`` moves generated frames toward a kept one (the roles swapped: the
    motion leaves each generated frame where the decode is and as fast; the hint's side of the difference is
    ``kept_content``'s, its kept frames alone), so the generated frames are the decode exactly and the seam is
    eased inside the kept stretch; kept frames further from a generated one are the hint's exactly."""
    kept = hint.kept_frames()
    base = kept_content(hint.poses, hint.trans, hint.expressions, kept, hint.specs)  # the kept frames alone
    generated = {p: ~k for p, k in kept.items() if not k.all()}  # the generated frames, as the side that holds
    moved = _offset(generated, body, base, hint.specs, length)
    return keep_exactly(dataclasses.replace(hint, poses=moved[0], trans=moved[1], expressions=moved[2]), body)


def _offset(holds: dict, own, body, specs, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``offset_join`` over ``holds`` (``{part: [T] bool}``, each with some True: where ``own`` holds), ``own`` (poses [T, 165],
    trans [T, 3], expressions [T, 100]: what holds on the kept frames) and ``body`` (moved elsewhere)."""
    poses, trans, expressions = (np.array(x, np.float64) for x in body)
    n = len(poses)
    out = poses.reshape(n, NUM_JOINTS, 3)
    own_trans, own_ex = np.asarray(own[1], np.float64), np.asarray(own[2], np.float64)
    own = np.asarray(own[0], np.float64).reshape(n, NUM_JOINTS, 3)
    spec = {p.name: p for p in specs}
    for part, kept in holds.items():
        gap = np.flatnonzero(~kept)
        before, after = (x[gap] for x in _neighbours(kept))
        span = np.where((before >= 0) & (after >= 0), np.minimum(length, after - before), length).astype(np.float64)
        near = ((before >= 0) & (gap - before < span)) | ((after >= 0) & (after - gap < span))
        gap, before, after, span = gap[near], before[near], after[near], span[near]
        if not len(gap):
            continue
        joints = list(spec[part].joints)
        e = spec[part].expressions
        channels = [(out[:, joints], own[:, joints], True)]  # (generated, hint, rotations)
        if spec[part].translation:
            channels.append((trans, own_trans, False))
        if e:
            channels.append((expressions[:, :e], own_ex[:, :e], False))
        moved = [np.zeros((len(gap),) + g.shape[1:]) for g, _, _ in channels]
        for side, d, direction in ((before, gap - before, 1), (after, after - gap, -1)):
            has = side >= 0
            if not has.any():
                continue
            w0, w1 = (np.where(has, w, 0.0) for w in _hermite(d.astype(np.float64), span))
            for acc, (g, h, rot) in zip(moved, channels, strict=True):
                delta, dv = _seam_offsets(g, h, kept, side[has], direction, rot)
                shape = (-1,) + (1,) * (delta.ndim - 1)
                acc[has] += w0[has].reshape(shape) * delta + w1[has].reshape(shape) * dv
        g = Rotation.from_rotvec(out[gap][:, joints].reshape(-1, 3))
        out[np.ix_(gap, joints)] = (g * Rotation.from_rotvec(moved[0].reshape(-1, 3))).as_rotvec().reshape(len(gap), len(joints), 3)
        for acc, (values, _, _) in zip(moved[1:], channels[1:], strict=True):
            values[gap] += acc  # trans, or a view of the expressions
    return out.reshape(n, 165).astype(np.float32), trans.astype(np.float32), expressions.astype(np.float32)


def keep_exactly(hint: Hint, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) with the hint's own values where it keeps a
    part on a frame: the part's joints' axis-angles (and the translation and expression coefficients, for the
    part holding them); and what no part holds (``unheld``) as the hint has it (``kept_content``) on every
    frame."""

    poses, trans, expressions = (np.array(x) for x in body)
    spec = {p.name: p for p in hint.specs}
    for part, frames in hint.kept_frames().items():
        cols = (3 * np.asarray(spec[part].joints)[:, None] + np.arange(3)).ravel()
        poses[np.ix_(frames, cols)] = hint.poses[np.ix_(frames, cols)]
        if spec[part].translation:
            trans[frames] = hint.trans[frames]
        expressions[np.ix_(frames, np.arange(spec[part].expressions))] = hint.expressions[np.ix_(frames, np.arange(spec[part].expressions))]
    joints, free_trans, first_free_expression = unheld(hint.specs)
    cols = (3 * joints[:, None] + np.arange(3)).ravel()
    poses[:, cols] = hint.poses[:, cols]
    if free_trans:
        trans[:] = hint.trans
    expressions[:, first_free_expression:] = hint.expressions[:, first_free_expression:]
    return poses, trans, expressions


def join_hint(hint: Hint, body) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The decoded ``body`` (poses [T, 165], trans [T, 3], expressions [T, 100]) joined with the kept motion as
    ``hint.join`` says: ``"offset"`` (``offset_join``, then ``keep_exactly``), ``"blend"`` (``blend_join``),
    ``"cut"`` (``keep_exactly``) or ``"decode"`` (unchanged); a hint of tokens only, or one that keeps nothing, leaves it unchanged."""
    if hint.poses is None or hint.join == "decode" or not hint.given.any():
        return body
    if hint.join == "blend":
        return blend_join(hint, body)
    if hint.join == "offset":
        body = offset_join(hint, body)
    return keep_exactly(hint, body)


@dataclasses.dataclass(frozen=True)
class HintSpec:
    """A hint as text: ``motion`` (a BEAT2 npz path) and either what to keep (``frames`` "A:B,...", ``parts``
    "hands,lower"; neither = all of it) or what to redo (``regenerate_frames``, ``regenerate_parts``; the rest
    is kept); ``join``: how kept and generated frames join (``HINT_JOINS``; None: ``"offset"``). Errors name
    the fields as ``labels`` says (the CLI's flags: ``magjax.commands.generate``), by
    default ``hint.<field>``."""

    motion: str | None = None
    frames: str | None = None
    parts: str | None = None
    regenerate_frames: str | None = None
    regenerate_parts: str | None = None
    join: str | None = None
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
