"""Convert the SHOW (TalkSHOW) release to a BEAT2-format root.

SHOW release layout (``yhw-yhw/SHOW`` tools/datasets/README.md)::

    <speaker>/<video_fn>/<seq_fn>.pkl   per-clip SMPL-X fit, 30 fps, at most 10 s
    <speaker>/<video_fn>/<seq_fn>.wav   audio at 22 kHz (from ``{speaker}_wav_tar.tar.gz``)

speakers chemistry, conan, oliver, seth. Each pickle holds a dict with (bs = frames)
``global_orient (bs,3)``, ``body_pose_axis (bs,21,3)``, ``jaw_pose``, ``leye_pose``, ``reye_pose``
``(bs,3)``, ``left_hand_pose``/``right_hand_pose (bs,12)`` as **12 PCA coefficients** of SMPL-X's hand
space (``use_pca=True, num_pca_comps=12, flat_hand_mean=False``), ``expression (bs,100)``,
``betas (300)``, ``transl (bs,3)``, plus camera fields that are not needed here.

Conversion: hand PCA coefficients become 45 axis-angle values per hand with the SMPL-X model's
``hands_components`` (so ``--smplx-model`` is required when the pickles hold PCA hands), the 55 joints
are concatenated in SMPL-X order into ``poses [T, 165]``, audio is resampled to 16 kHz, clips shorter
than 3 s are dropped (MAG / TalkSHOW protocol), and the split is TalkSHOW's ``train_val_test.json``
when given, else a seeded 80/10/10 split per speaker. Clip ids become
``<1-4>_<speaker>_1_<k>_<k>`` (recording type 1, so no emotion label is implied); ``show_index.csv``
maps each id back to its SHOW path. SHOW ships pickles, which can execute code when loaded: they are
read only when the caller passes ``trust_pickle=True`` (``--trust-pickle``).
"""

from __future__ import annotations

import json
import os
import pickle

import numpy as np

from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError, ModelFileError
from magjax.core.parts import EXPRESSION_DIM
from magjax.readers import beat2
from magjax.readers.audio import load_audio, write_audio
from magjax.readers.speakers import Speaker, SpeakerSet

SHOW_SPEAKERS = ("chemistry", "conan", "oliver", "seth")
MIN_SECONDS = 3.0
_POSE_KEYS = ("global_orient", "body_pose_axis", "jaw_pose", "leye_pose", "reye_pose", "left_hand_pose", "right_hand_pose")


def _hand_components(smplx_model):
    if smplx_model is None:
        return None
    if not os.path.exists(smplx_model):
        raise ModelFileError(f"SMPL-X model file not found: {smplx_model}; pass --smplx-model SMPLX_NEUTRAL_2020.npz")
    with np.load(smplx_model, allow_pickle=False) as data:
        if "hands_componentsl" not in data.files:
            raise ModelFileError(f"{smplx_model}: no hands_componentsl/hands_componentsr; pass an SMPL-X model file")
        return np.asarray(data["hands_componentsl"], np.float64), np.asarray(data["hands_componentsr"], np.float64)


def _hand(pose, components, path, side):
    pose = np.asarray(pose, np.float64).reshape(len(pose), -1)
    if pose.shape[1] == 45:
        return pose
    if components is None:
        raise DataError(
            f"{path}: {side} hand has {pose.shape[1]} PCA coefficients; pass --smplx-model (its hands_components turn them into 45 "
            f"rotations)"
        )
    return pose @ components[: pose.shape[1]]


def read_show_clip(path: str, components=None, *, trust_pickle: bool = False) -> beat2.Motion:
    """One SHOW pickle as BEAT2 motion (30 fps)."""
    if not trust_pickle:
        raise DataError(
            f"{path}: SHOW clips are Python pickles, which can run code when loaded; rerun with --trust-pickle if you trust these files"
        )
    try:
        with open(path, "rb") as fh:
            raw = pickle.load(fh)
    except Exception as exc:  # a corrupt pickle can raise nearly anything
        raise DataError(f"{path}: cannot unpickle ({type(exc).__name__}: {exc}); re-extract the SHOW archive") from None
    if isinstance(raw, (list, tuple)) and raw and isinstance(raw[0], dict):
        raw = raw[0]
    if not isinstance(raw, dict):
        raise DataError(f"{path}: expected a dict of SMPL-X parameters, got {type(raw).__name__}")
    missing = [k for k in _POSE_KEYS + ("transl", "betas", "expression") if k not in raw]
    if missing:
        raise DataError(f"{path}: missing SHOW keys {missing}")
    arr = {k: np.asarray(v, np.float64) for k, v in raw.items() if k in _POSE_KEYS + ("transl", "betas", "expression")}
    n = arr["global_orient"].reshape(-1, 3).shape[0]
    comps = components if components is not None else (None, None)
    poses = np.concatenate(
        [
            arr["global_orient"].reshape(n, 3),
            arr["body_pose_axis"].reshape(n, 63),
            arr["jaw_pose"].reshape(n, 3),
            arr["leye_pose"].reshape(n, 3),
            arr["reye_pose"].reshape(n, 3),
            _hand(arr["left_hand_pose"], comps[0], path, "left"),
            _hand(arr["right_hand_pose"], comps[1], path, "right"),
        ],
        axis=1,
    )
    betas = arr["betas"].reshape(-1) if arr["betas"].ndim == 1 or arr["betas"].shape[0] == 1 else arr["betas"][0]
    if arr["expression"].size != n * EXPRESSION_DIM:
        raise DataError(f"{path}: 'expression' must be [{n}, {EXPRESSION_DIM}] (SHOW's FLAME coefficients, one row per frame), "
                        f"got {list(arr['expression'].shape)}; re-extract the SHOW archive")
    motion = beat2.Motion(
        poses.astype(np.float32), arr["transl"].reshape(n, 3).astype(np.float32), betas.astype(np.float32),
        arr["expression"].reshape(n, EXPRESSION_DIM).astype(np.float32), FPS,
    )
    for key, value in (("poses", motion.poses), ("transl", motion.trans), ("expression", motion.expressions)):
        if not np.all(np.isfinite(value)):
            raise DataError(f"{path}: '{key}' has NaN/Inf values")
    return motion


def _find_clips(src):
    clips = []
    for speaker in SHOW_SPEAKERS:
        base = os.path.join(src, speaker)
        if not os.path.isdir(base):
            continue
        for dirpath, _, files in os.walk(base):
            for f in sorted(files):
                if f.endswith(".pkl"):
                    rel = os.path.relpath(os.path.join(dirpath, f[:-4]), src)
                    clips.append((speaker, rel.replace(os.sep, "/")))
    return sorted(clips)


def _split(clips, split_json, seed):
    if split_json:
        with open(split_json) as fh:
            table = json.load(fh)
        lookup = {p.rstrip("/"): s for s in ("train", "val", "test") for p in table.get(s, [])}
        return {rel: lookup.get(rel) for _, rel in clips}
    out = {}
    rng = np.random.default_rng(seed)
    for speaker in SHOW_SPEAKERS:
        rels = [rel for s, rel in clips if s == speaker]
        order = rng.permutation(len(rels))
        n_test = n_val = max(1, int(round(0.1 * len(rels)))) if len(rels) >= 3 else 0
        for rank, k in enumerate(order):
            out[rels[k]] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
    return out


def convert_show(
    src: str,
    out: str,
    *,
    trust_pickle: bool = False,
    smplx_model: str | None = None,
    wav_src: str | None = None,
    split_json: str | None = None,
    seed: int = 0,
) -> dict:
    """Convert a SHOW root to a BEAT2-format root; returns a summary."""
    if not os.path.isdir(src):
        raise DataError(f"SHOW root not found: {src}; extract {{speaker}}_pkl_tar.tar.gz there")
    clips = _find_clips(src)
    if not clips:
        raise DataError(f"{src}: no SHOW clips (<speaker>/<video>/<clip>.pkl for speakers {', '.join(SHOW_SPEAKERS)})")
    if not trust_pickle:
        read_show_clip(os.path.join(src, clips[0][1] + ".pkl"))  # raises the --trust-pickle message
    components = _hand_components(smplx_model)
    # first pass: drop clips shorter than MIN_SECONDS before splitting, so every split gets real clips
    long_enough = [
        (speaker, rel) for speaker, rel in clips
        if read_show_clip(os.path.join(src, rel + ".pkl"), components, trust_pickle=True).num_frames >= MIN_SECONDS * FPS
    ]
    skipped = len(clips) - len(long_enough)
    clips = long_enough
    splits = _split(clips, split_json, seed)
    speakers = tuple(Speaker(i + 1, name, i) for i, name in enumerate(SHOW_SPEAKERS))
    by_name = {s.name: s for s in speakers}
    for sub in (beat2.MOTION_DIR, beat2.AUDIO_DIR):
        os.makedirs(os.path.join(out, sub), exist_ok=True)
    rows, index, counters, seconds = [], [], {}, 0.0
    for speaker, rel in clips:
        split = splits.get(rel)
        if split is None:
            skipped += 1
            continue
        motion = read_show_clip(os.path.join(src, rel + ".pkl"), components, trust_pickle=True)
        wav = os.path.join(wav_src or src, rel + ".wav")
        audio = load_audio(wav, SAMPLE_RATE)
        spk = by_name[speaker]
        counters[speaker] = counters.get(speaker, 0) + 1
        k = counters[speaker]
        clip_id = f"{spk.id}_{speaker}_1_{k}_{k}"
        beat2.save_motion(os.path.join(out, beat2.MOTION_DIR, clip_id + ".npz"), motion)
        write_audio(os.path.join(out, beat2.AUDIO_DIR, clip_id + ".wav"), audio, SAMPLE_RATE)
        rows.append((clip_id, split))
        index.append((clip_id, rel))
        seconds += motion.num_frames / motion.fps
    with open(os.path.join(out, beat2.SPLIT_FILE), "w") as fh:
        fh.write("id,type\n" + "".join(f"{c},{s}\n" for c, s in rows))
    with open(os.path.join(out, "show_index.csv"), "w") as fh:
        fh.write("id,show_path\n" + "".join(f"{c},{r}\n" for c, r in index))
    with open(os.path.join(out, "speakers.json"), "w") as fh:
        json.dump(SpeakerSet(speakers, len(speakers)).to_json(), fh, indent=1)
    return {"sequences": len(rows), "skipped": skipped, "minutes": seconds / 60,
            "speakers": sorted(counters)}
