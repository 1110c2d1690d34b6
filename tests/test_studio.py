"""``magjax serve``'s studio without a model: finished uploads kept within a count and a disk bound (the
oldest finished removed first, with their files and result motion)."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from magjax.web.motions import MotionStore, ViewMotion
from magjax.web.studio import Job, Studio, StudioConfig


def _studio(tmp_path, **cfg) -> Studio:
    studio = object.__new__(Studio)  # the upload bookkeeping alone: no run loaded
    studio.cfg, studio.root, studio.store = StudioConfig(**cfg), str(tmp_path), MotionStore()
    studio.jobs, studio.waiting, studio.finished = {}, [], []
    return studio


def _finished_job(studio, i: int, mb: float, state: str = "done") -> Job:
    folder = os.path.join(studio.root, f"j{i}")
    os.makedirs(folder)
    with open(os.path.join(folder, "motion.npz"), "wb") as fh:
        fh.write(b"\0" * int(mb * 2**20))
    motion = studio.store.add(ViewMotion(f"take{i}", np.zeros((2, 55, 3), np.float32), 30, None))
    job = Job(f"j{i}", f"take{i}.wav", folder, os.path.join(folder, "take.wav"), state=state, motion_id=motion)
    studio.jobs[job.id] = job
    if state in ("done", "failed"):
        studio.finished.append(job.id)
    return job


def test_finished_uploads_are_kept_within_the_count_oldest_first(tmp_path):
    studio = _studio(tmp_path, keep_results=3)
    jobs = [_finished_job(studio, i, 0.1, "failed" if i == 1 else "done") for i in range(5)]
    running = _finished_job(studio, 9, 0.1, "running")
    assert studio.evict() == ["j0", "j1"]
    assert set(studio.jobs) == {"j2", "j3", "j4", "j9"} and studio.finished == ["j2", "j3", "j4"]
    assert not os.path.exists(jobs[0].folder) and os.path.exists(jobs[2].folder) and os.path.exists(running.folder)
    assert [m["name"] for m in studio.store.infos()] == ["take2", "take3", "take4", "take9"]  # results go with them
    assert studio.evict() == []


def test_finished_uploads_are_kept_within_the_disk_bound(tmp_path):
    studio = _studio(tmp_path, keep_results=100, keep_mb=2.5)
    for i in range(4):
        _finished_job(studio, i, 1.0)
    assert studio.evict() == ["j0", "j1"] and studio.finished == ["j2", "j3"]
    studio.cfg = dataclasses.replace(studio.cfg, keep_mb=0.5)
    assert studio.evict() == ["j2", "j3"] and studio.jobs == {} and os.listdir(tmp_path) == []


def test_motion_ids_are_not_reused_after_a_removal():
    store = MotionStore()
    a = store.add(ViewMotion("a", np.zeros((1, 55, 3), np.float32), 30, None))
    store.remove(a)
    assert store.add(ViewMotion("b", np.zeros((1, 55, 3), np.float32), 30, None)) != a
