"""What the viewer page draws: BEAT2-format motions as joint positions, held by the server under ids.

A motion (any BEAT2-format npz: ``poses`` [T, 165] axis-angle, ``trans`` [T, 3], ``betas``; magjax's or
another project's, subsampled to 30 fps by ``load_motion``) becomes forward-kinematics joint positions and
its chin, [T, 56, 3] float32 (SMPL-X axes: y up, z forward, metres), sent to the page as raw little-endian bytes;
the page draws the bones from ``PARENTS`` and computes the per-frame metrics (wrist speed) from them.

Dimension legend: T frames, 56 drawn points (SMPL-X's 55 joints and the chin).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import threading

import numpy as np

from magjax.body import PARENTS, BodyModel, default_body_model
from magjax.body.frames import DRAWN_PARENTS_EXTRA, drawn_joints
from magjax.body.skeleton import JOINT_NAMES
from magjax.core.conventions import FPS
from magjax.core.errors import DataError
from magjax.output.avatar import Avatar
from magjax.output.expressions import vrm_expressions
from magjax.output.retarget import retarget
from magjax.readers.audio import AudioStream
from magjax.readers.beat2 import Motion, load_motion
from magjax.web.face_mesh import HeadMesh, face_track

#: frames per forward-kinematics call for the short bursts of a live stream (one compiled shape)
LIVE_CHUNK = 32


class NotHeld(DataError):
    """A motion, job or file the server does not hold (HTTP 404)."""


@dataclasses.dataclass(frozen=True)
class ViewMotion:
    """One drawable motion: ``joints`` [T, 56, 3] float32 at ``fps``, a display ``name``, the wav played with it
    (a path, or None), with an SMPL-X model's head mesh its ``face`` [T, 8 + E] (``face_mesh.face_track``), and the
    ``source`` motion (its avatar track is computed from it: ``MotionStore.avatar_track``)."""

    name: str
    joints: np.ndarray
    fps: int = FPS
    audio: str | None = None
    face: np.ndarray | None = None
    source: Motion | None = dataclasses.field(default=None, repr=False)

    def info(self, motion_id: str, avatar: bool = False) -> dict:
        """The motion's entry in the page's info: id, name, frames, fps and the URLs of its audio, face and avatar
        track."""
        return {"id": motion_id, "name": self.name, "frames": int(len(self.joints)), "fps": self.fps,
                "audio": f"/api/motions/{motion_id}/audio" if self.audio else None,
                "face": f"/api/motions/{motion_id}/face" if self.face is not None else None,
                "avatar": f"/api/motions/{motion_id}/avatar" if avatar and self.source is not None else None}


def motion_joints(body: BodyModel, motion: Motion, chunk: int | None = None) -> np.ndarray:
    """[T, 56, 3] float32 joint positions of ``motion`` (its betas and translation applied) and its chin (``drawn_joints``)."""
    kw = {} if chunk is None else {"chunk": chunk}
    return np.ascontiguousarray(drawn_joints(body, motion.poses, motion.betas, motion.trans, **kw), np.float32)


def poses_joints(body: BodyModel, poses: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """[n, 56, 3] float32 joint positions and chin of a live burst (poses [n, 165], trans [n, 3]), mean shape."""
    return np.ascontiguousarray(drawn_joints(body, poses, None, trans, chunk=LIVE_CHUNK), np.float32)


def avatar_track(body: BodyModel, motion: Motion, avatar: Avatar, chunk: int | None = None, head: HeadMesh | None = None) -> np.ndarray:
    """[T, 4 M + 3 + X] float32: ``motion`` retargeted onto ``avatar`` (``magjax.output.retarget``), per frame the local
    rotation of each node the motion moves (x, y, z, w: three.js's order; the M nodes ``avatar.moving``, the page's
    ``avatar.moving``; every other node keeps its rest pose), the hips node's translation,
    then the weights of the VRM expressions ``expression_names(head)`` (X of them, 0..1; ``magjax.output.expressions``).
    ``chunk``: frames per forward-kinematics call (a live burst's: ``LIVE_CHUNK``)."""
    moved = retarget(motion, body, avatar, **({} if chunk is None else {"chunk": chunk}))
    n = len(moved.local)
    _, weights = vrm_expressions(motion.poses, motion.expressions, head)
    return np.ascontiguousarray(np.concatenate([moved.local.reshape(n, -1), moved.hips, weights], 1), np.float32)


def expression_names(head: HeadMesh | None) -> list[str]:
    """The VRM expressions an avatar track carries with ``head`` (``vrm_expressions``: "aa" alone without a head)."""
    return list(vrm_expressions(np.zeros((1, 165)), np.zeros((1, 1)), head)[0])


def view_motion(name: str, motion: Motion, body: BodyModel, audio: str | None = None, head: HeadMesh | None = None) -> ViewMotion:
    """``motion`` as the page draws it: its joints and chin, and with ``head`` its face track."""
    face = None if head is None else face_track(body, motion.poses, motion.betas, motion.expressions, head.num_expressions)
    return ViewMotion(name, motion_joints(body, motion), motion.fps, audio, face, motion)


def load_view_motion(path: str, body: BodyModel, *, audio: str | None = None, name: str | None = None,
                     head: HeadMesh | None = None) -> ViewMotion:
    """A BEAT2 npz as a ``ViewMotion`` (``DataError`` naming the file when it is not one); ``audio``: a wav
    checked to open (it plays with the motion, cut or padded by the page to the motion's length); ``head``: an
    SMPL-X model's head mesh, whose face track the motion then carries."""
    motion = load_motion(path)
    if audio is not None:
        AudioStream(audio)  # a missing or unreadable file fails here, with its name
    return view_motion(name or os.path.splitext(os.path.basename(path))[0], motion, body, audio, head)


class MotionStore:
    """The motions the server offers, by id (``m0``, ``m1``, ... in the order added); thread-safe, since
    generation adds results from its worker thread. ``head``: the SMPL-X head mesh the page draws faces with (None:
    the skeleton only); ``avatar``: the humanoid the page moves each motion on (None: the skeleton; ``set_avatar``
    replaces it), on ``body``'s skeleton. An avatar track is computed once per motion and avatar: requests that come
    while it is being computed wait for that one computation."""

    def __init__(self, head: HeadMesh | None = None, avatar: Avatar | None = None, body: BodyModel | None = None):
        self.head, self.avatar, self.body = head, avatar, body
        self._lock = threading.Lock()
        self._motions: dict[str, ViewMotion] = {}
        self._tracks: dict[str, concurrent.futures.Future] = {}  # the current avatar's tracks, by motion id
        self._next = 0  # ids are never reused, also after a removal

    def set_avatar(self, avatar: Avatar | None) -> None:
        """Move every motion on ``avatar`` from now on (the tracks of the one before are dropped)."""
        with self._lock:
            self.avatar, self._tracks = avatar, {}

    def avatar_track(self, motion_id: str) -> np.ndarray:
        """[T, 4 M + 3 + X] float32: the motion on the current avatar (``avatar_track``), computed once per avatar
        (one computation in flight per motion: a second request waits for it)."""
        motion = self.get(motion_id)
        with self._lock:
            avatar, future = self.avatar, self._tracks.get(motion_id)
            if avatar is None:
                raise NotHeld("no avatar on this server: start it with --avatar FILE.vrm (or a Mixamo-named .glb), or drop one on the page")
            mine = future is None
            if mine:
                future = self._tracks[motion_id] = concurrent.futures.Future()
        if mine:
            try:
                future.set_result(avatar_track(self.body or default_body_model(), motion.source, avatar, head=self.head))
            except BaseException as exc:
                future.set_exception(exc)
                with self._lock:  # a failure is not kept: the next request tries again
                    if self._tracks.get(motion_id) is future:
                        del self._tracks[motion_id]
        return future.result()

    def add(self, motion: ViewMotion) -> str:
        """Hold ``motion`` under a new id, returned."""
        with self._lock:
            motion_id = f"m{self._next}"
            self._next += 1
            self._motions[motion_id] = motion
        return motion_id

    def remove(self, motion_id: str) -> None:
        """Forget a motion (an evicted upload's result); an id not held is ignored."""
        with self._lock:
            self._motions.pop(motion_id, None)
            self._tracks.pop(motion_id, None)

    def get(self, motion_id: str) -> ViewMotion:
        """The motion of ``motion_id``; NotHeld (404) when there is none."""
        with self._lock:
            if motion_id not in self._motions:
                raise NotHeld(f"no motion {motion_id!r} on this server")
            return self._motions[motion_id]

    def infos(self) -> list[dict]:
        """Every held motion's info."""
        with self._lock:
            return [m.info(k, self.avatar is not None) for k, m in self._motions.items()]


def skeleton_info() -> dict:
    """The skeleton the page draws: parents [56] (-1 for the root; SMPL-X's 55 joints and the chin hung from the
    jaw, ``drawn_joints``), their names, the wrists' indices."""
    return {"parents": list(PARENTS) + list(DRAWN_PARENTS_EXTRA), "names": list(JOINT_NAMES) + ["chin"],
            "wrists": [JOINT_NAMES.index("left_wrist"), JOINT_NAMES.index("right_wrist")]}
