"""Generation behind the page: a stage-2 run loaded once, a bounded queue of upload jobs on one worker
thread, and live streams (``GestureStream``) over WebSocket connections, at most ``max_live`` at once.

A job holds an uploaded wav (and optionally a transcript or a TextGrid) in its own temporary folder; it is
checked when it is submitted (the same ``check_audio`` and the same one-line message as ``magjax generate``)
and generated with ``generate_files`` on the loaded run. Its results (npz, and on request BVH and mp4)
stay in that folder until the server stops.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import itertools
import os
import re
import shutil
import tempfile
import time
import urllib.parse

import numpy as np

from magjax.body import resolve_body_model
from magjax.core.conventions import SAMPLE_RATE
from magjax.core.errors import DataError, MagjaxError
from magjax.core.live import LIVE, LiveConfig
from magjax.generation.files import check_audio, generate_files
from magjax.generation.generator import Generator
from magjax.generation.sampling import SamplerConfig
from magjax.generation.stream import GestureStream
from magjax.output.export import export_bvh
from magjax.output.render import render
from magjax.readers.beat2 import Motion, load_motion
from magjax.web.face_mesh import face_track
from magjax.web.limits import SERVE
from magjax.web.motions import LIVE_CHUNK, MotionStore, NotHeld, avatar_track, poses_joints, view_motion

DOWNLOADS = {"npz": "motion.npz", "bvh": "motion.bvh", "mp4": "motion.mp4"}


@dataclasses.dataclass(frozen=True)
class StudioConfig:
    """Limits and live settings of ``magjax serve``: the limits of ``ServeLimits`` (``magjax.web.limits``: what each
    means, and the defaults) and the live streams' timing ``live`` (``LiveConfig``: hop, right and HuBERT context) and
    ``sampler``."""

    queue: int = SERVE.queue
    max_live: int = SERVE.max_live
    max_upload_mb: float = SERVE.max_upload_mb
    live_backlog: float = SERVE.live_backlog
    keep_results: int = SERVE.keep_results
    keep_mb: float = SERVE.keep_mb
    live: LiveConfig = LIVE
    sampler: SamplerConfig = SamplerConfig()


class QueueFull(DataError):
    """An upload refused because ``--queue`` uploads wait already (HTTP 503)."""


@dataclasses.dataclass
class Job:
    """One upload's generation: ``state`` queued | running | done | failed, ``progress`` in [0, 1], the
    one-line ``error`` when it failed, and ``motion_id`` of its result in the ``MotionStore``."""

    id: str
    name: str
    folder: str
    audio: str
    transcript: str | None = None
    textgrid: str | None = None
    speaker: str | None = None
    state: str = "queued"
    progress: float = 0.0
    error: str | None = None
    motion_id: str | None = None
    seconds: float = 0.0

    def info(self, position: int | None) -> dict:
        """The job as the page polls it: state, progress, error, its motion, time, queue position and downloads when
        done."""
        out = {"id": self.id, "name": self.name, "state": self.state, "progress": round(self.progress, 3),
               "error": self.error, "motion": self.motion_id, "seconds": round(self.seconds, 2)}
        if position is not None:
            out["position"] = position
        if self.state == "done":
            out["downloads"] = {k: f"/api/jobs/{self.id}/{v}" for k, v in DOWNLOADS.items()}
        return out


def _safe_name(filename: str, default: str) -> str:
    """The upload's base name (percent-decoded) with anything but letters, digits, ``._-`` replaced (never a path)."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", os.path.basename(urllib.parse.unquote(filename or "")))
    return name if name.strip("._") else default


def _folder_mb(root: str) -> float:
    """MB of the files under ``root``."""
    total = 0
    for folder, _, files in os.walk(root):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.path.getsize(os.path.join(folder, f))
    return total / 2**20


class Studio:
    """The loaded run and what the page asks of it. Created by ``Studio.open``; ``close`` removes the
    jobs' folders."""

    def __init__(self, gen: Generator, store: MotionStore, cfg: StudioConfig, smplx_model: str | None = None):
        self.gen, self.store, self.cfg = gen, store, cfg
        self.speakers = gen.model.speakers
        self.body = resolve_body_model(smplx_model)
        self.root = tempfile.mkdtemp(prefix="magjax-serve-")
        self.jobs: dict[str, Job] = {}
        self.waiting: list[str] = []
        self.finished: list[str] = []  # done or failed, oldest first (evict's order)
        self._ids = itertools.count()
        self.pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="magjax-generate")
        self.queue: asyncio.Queue | None = None
        self.worker: asyncio.Task | None = None
        self.live = 0
        self.checking = 0  # uploads admitted and being checked: they hold a place in the queue

    @classmethod
    def open(cls, checkpoint: str, store: MotionStore, cfg: StudioConfig, *, hubert_model: str | None = None,
             smplx_model: str | None = None, warm: bool = True) -> Studio:
        """Load ``checkpoint`` and (``warm``) compile the live stream's programs once, so that neither the
        first upload nor the first live connection waits for XLA."""
        gen = Generator.load(checkpoint, hubert_model=hubert_model)
        studio = cls(gen, store, cfg, smplx_model)
        if warm:
            studio.new_stream(None).warm_up()
            rest = np.zeros((1, 165), np.float32)
            poses_joints(studio.body, rest, np.zeros((1, 3), np.float32))
            if store.head is not None:
                face_track(studio.body, rest, None, np.zeros((1, 100), np.float32), store.head.num_expressions, chunk=LIVE_CHUNK)
        return studio

    # ------------------------------------------------------------------ uploads
    async def start(self) -> None:
        """Start the generation worker (in the server's event loop)."""
        self.queue = asyncio.Queue()  # bounded by submit's admission (waiting + being checked <= cfg.queue)
        self.worker = asyncio.get_running_loop().create_task(self._work())

    async def stop(self) -> None:
        """Cancel the worker, stop the pool and remove the jobs' files."""
        if self.worker is not None:
            self.worker.cancel()
        self.pool.shutdown(wait=False, cancel_futures=True)
        shutil.rmtree(self.root, ignore_errors=True)

    def new_job(self, name: str) -> Job:
        """A job folder for an upload named ``name`` (its wav is written there before ``submit``)."""
        job_id = f"j{next(self._ids)}"
        folder = os.path.join(self.root, job_id)
        os.makedirs(folder)
        audio = os.path.join(folder, _safe_name(name, "speech.wav"))
        return Job(job_id, os.path.basename(audio), folder, audio)

    def discard(self, path: str) -> None:
        """Remove the job folder holding ``path`` (an upload that was refused)."""
        folder = os.path.dirname(path)
        if os.path.dirname(folder) == self.root:
            shutil.rmtree(folder, ignore_errors=True)

    def _message(self, job: Job, exc: BaseException) -> str:
        """The CLI's one-line message, the job folder taken out of the paths (the user knows their file by name)."""
        text = str(exc) if isinstance(exc, MagjaxError) else f"unexpected {type(exc).__name__}: {exc}"
        return text.replace(job.folder + os.sep, "")

    async def submit(self, job: Job) -> dict:
        """Check the upload and queue it; ``DataError`` (the one-line message) when it is not usable or the
        queue is full."""
        if len(self.waiting) + self.checking >= self.cfg.queue:  # a place is taken before the first await: atomic
            shutil.rmtree(job.folder, ignore_errors=True)
            raise QueueFull(f"the queue is full ({self.cfg.queue} uploads waiting, --queue): try again when one is done")
        self.checking += 1
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, self._check, job)
        except Exception as exc:  # noqa: BLE001 - every failure is the upload's one line
            shutil.rmtree(job.folder, ignore_errors=True)
            raise DataError(self._message(job, exc)) from None
        except BaseException:  # cancelled (the client went away): nothing kept
            shutil.rmtree(job.folder, ignore_errors=True)
            raise
        finally:
            self.checking -= 1
        self.jobs[job.id] = job
        self.waiting.append(job.id)
        self.queue.put_nowait(job.id)
        return self.job_info(job.id)

    def _check(self, job: Job) -> None:
        check_audio(job.audio, job.textgrid)
        if job.speaker:
            self.speakers.lookup(job.speaker)

    def job_info(self, job_id: str) -> dict:
        """The info of ``job_id``; NotHeld (404) when there is none."""
        if job_id not in self.jobs:
            raise NotHeld(f"no job {job_id!r} on this server")
        position = self.waiting.index(job_id) if job_id in self.waiting else None
        return self.jobs[job_id].info(position)

    async def _work(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            job = self.jobs[await self.queue.get()]
            self.waiting.remove(job.id)
            job.state = "running"
            try:
                await loop.run_in_executor(self.pool, self._generate, job)
                job.state = "done"
            except Exception as exc:  # noqa: BLE001 - reported in the job; the server goes on
                job.state, job.error = "failed", self._message(job, exc)
            self.finished.append(job.id)
            self.evict()

    def evict(self) -> list[str]:
        """Remove the oldest finished uploads (folder, job, result motion) until at most ``keep_results`` are
        kept and their folders take at most ``keep_mb``; returns the ids removed. Waiting and running jobs stay."""
        gone = []
        while self.finished and (len(self.finished) > self.cfg.keep_results or _folder_mb(self.root) > self.cfg.keep_mb):
            job = self.jobs.pop(self.finished.pop(0))
            shutil.rmtree(job.folder, ignore_errors=True)
            if job.motion_id is not None:
                self.store.remove(job.motion_id)
            gone.append(job.id)
        return gone

    def _generate(self, job: Job) -> None:
        t0 = time.perf_counter()
        out = os.path.join(job.folder, DOWNLOADS["npz"])

        def progress(done, total):
            job.progress = done / max(total, 1)

        for result in generate_files("", job.audio, out, textgrid=job.textgrid, transcript=job.transcript,
                                     speaker=job.speaker, sampler=self.cfg.sampler, generator=self.gen, on_progress=progress):
            if result.error:
                raise DataError(result.error)
        motion = load_motion(out)
        job.motion_id = self.store.add(view_motion(os.path.splitext(job.name)[0], motion, self.body, job.audio, self.store.head))
        job.progress, job.seconds = 1.0, time.perf_counter() - t0

    async def download(self, job_id: str, filename: str) -> str:
        """The path of a finished job's ``motion.npz`` / ``.bvh`` / ``.mp4`` (BVH and mp4 made on first request)."""
        info = self.job_info(job_id)
        if info["state"] != "done":
            raise DataError(f"job {job_id} is {info['state']}: its files come when it is done")
        if filename not in DOWNLOADS.values():
            raise NotHeld(f"no file {filename!r}: a job has {', '.join(DOWNLOADS.values())}")
        job = self.jobs[job_id]
        path = os.path.join(job.folder, filename)
        if not os.path.exists(path):
            await asyncio.get_running_loop().run_in_executor(None, self._export, job, filename)
        return path

    def _export(self, job: Job, filename: str) -> None:
        npz = os.path.join(job.folder, DOWNLOADS["npz"])
        if filename.endswith(".bvh"):
            export_bvh(npz, os.path.join(job.folder, filename))
        else:
            render(npz, os.path.join(job.folder, filename), audio=job.audio)

    # ------------------------------------------------------------------ live
    def new_stream(self, speaker: str | None, rate: int = SAMPLE_RATE) -> GestureStream:
        """A ``GestureStream`` at the server's live settings for ``speaker`` (id or name; None: the first)."""
        who = self.speakers.lookup(speaker if speaker else self.speakers.speakers[0].id)
        if not 8000 <= rate <= 192000:
            raise DataError(f"live audio at {rate} Hz: send 8-192 kHz PCM (16 kHz is what the model hears)")
        try:
            stream = GestureStream(self.gen, speaker=who.index, sampler=self.cfg.sampler, live=self.cfg.live, sample_rate=rate)
        except ValueError as exc:
            raise DataError(f"--hop: {exc}") from None
        if self.store.avatar is not None:  # compile the live bursts' retargeting now, not inside the stream
            avatar_track(self.body, Motion.from_poses(np.zeros((1, 165), np.float32), np.zeros((1, 3), np.float32)),
                         self.store.avatar, chunk=LIVE_CHUNK)
        return stream


class LiveSession:
    """One connection's stream: ``feed`` pushes 16-bit PCM blocks (each with the time it arrived) and returns
    the frames that became final, as joint positions (and, with the store's head mesh, their face track: the page
    draws the live face on it; with the store's avatar when the stream started, the frames on it: ``avatar_track``);
    runs on its own thread, one block after another."""

    def __init__(self, studio: Studio, stream: GestureStream):
        self.studio, self.stream = studio, stream
        self.avatar = studio.store.avatar  # a later drop moves the next stream
        self.pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="magjax-live")
        self.sent = 0

    def feed(self, blocks: list[tuple[bytes, float]], finish: bool = False) -> dict | None:
        """Push PCM blocks ``(16-bit LE bytes, capture time)`` (and the end, when ``finish``); the ``frames`` message of
        what is ready since the last call (joints, latencies, the face and avatar tracks when drawn), or None."""
        for data, at in blocks:
            if len(data) % 2:
                raise DataError(f"a live audio block of {len(data)} bytes: send 16-bit PCM (2 bytes a sample)")
            self.stream.push(np.frombuffer(data, "<i2").astype(np.float32) / 32768.0, at=at)
        if finish:
            self.stream.finish()
        frames = self.stream.pull()
        if not len(frames):
            return None
        joints = poses_joints(self.studio.body, frames.poses, frames.trans)
        self.sent += len(frames)
        msg = {"type": "frames", "first": int(frames.index[0]), "n": len(frames),
               "joints": np.round(joints.reshape(-1), 4).tolist(),
               "server_latency": np.round(frames.latency_s, 4).tolist()}
        head = self.studio.store.head
        if head is not None:  # the head mesh's track: head and jaw quaternions, then the coefficients
            face = face_track(self.studio.body, frames.poses, None, frames.expressions, head.num_expressions, chunk=LIVE_CHUNK)
            msg["face"] = np.round(face.reshape(-1), 5).tolist()
        if self.avatar is not None:  # the moving nodes' rotations, the hips' translation, the expressions
            moved = avatar_track(self.studio.body, Motion.from_poses(frames.poses, frames.trans, frames.expressions), self.avatar,
                                 chunk=LIVE_CHUNK, head=self.studio.store.head)
            msg["avatar"] = np.round(moved.reshape(-1), 5).tolist()
        return msg

    def close(self) -> None:
        """Stop the session's worker thread."""
        self.pool.shutdown(wait=False, cancel_futures=True)
