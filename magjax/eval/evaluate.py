"""``magjax evaluate``: the field's metrics for a trained checkpoint on a cache's test split.

Protocol (EMAGE's, beat2_emage.md sections 5-6):
* stage-2 checkpoints generate every test sequence at full length with the long-form sampler (64-frame
  windows, 4 seed frames carried, first window from the rest pose), from the sequence's audio, its
  TextGrid words when there are any, and its speaker; stage-1 checkpoints reconstruct the sequences
  (encode-decode with the latent mean) and add Rec.
* FGD: evaluator features of whole sequences (cut to a multiple of 32 frames), 55-joint rot6d with the
  root orientation and no translation, pooled over all sequences for ground truth and for the method.
* BC: forward kinematics with the sequence's betas and zero translation; mean joint speeds from the
  training split (with translation, as EMAGE's ``mean_vel_smplxflame_30.npy``); EMAGE's original recipe
  (sigma 0.3 s, threshold 0.3, its 60-frame index offset); dataset BC weighted by T - 120.
* Diversity: EMAGE's L1div over the 55 joints of the method's motion.
* wrist-loudness r: magjax's frame-by-frame audio-motion coupling diagnostic
  (``metrics.wrist_loudness_correlation``), reported next to the literature metrics, never instead.
* ``setting="show"``: TalkSHOW's evaluation (upper body and hands): BC sigma 0.5 s, Diversity over the
  upper-body and hand joints, FGD on rot6d with the lower body and root set to identity.

Controls (``controls=True``) add rows that tell whether the model listens: the same model on the audio
and its words shuffled by phrase (or in 1-s blocks, ``shuffle="seconds"``; ``magjax.eval.shuffle``), scored
against the true audio, the training mean pose held still, and random
windows of training motion strung together to the test lengths (as many draws per sequence as the
method has samples; their FGD varies with the draw, so compare over several seeds).
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from magjax.body import default_body_model, merge_parts, motion_to_parts
from magjax.body.frames import joint_positions, poses_to_rot6d, rot6d_to_poses
from magjax.body.parts import PART_JOINTS
from magjax.conventions import FPS
from magjax.data.beat2 import Beat2Corpus
from magjax.data.cache import FeatureCache
from magjax.errors import DataError, ModelFileError
from magjax.eval.evaluator import load_evaluator
from magjax.eval.metrics import (
    beat_consistency,
    dataset_beat_consistency,
    frechet_distance,
    l1_diversity,
    mean_joint_speed,
    wrist_loudness_correlation,
)
from magjax.eval.shuffle import shuffle as shuffle_audio
from magjax.generation.generator import Generator
from magjax.generation.sampling import SamplerConfig
from magjax.geometry import matrix_to_rot6d, rot6d_to_axis_angle, rot6d_to_matrix
from magjax.train.runs import load_run
from magjax.train.vae_task import reconstruction_report

# the control row's name for each ``shuffle``
SHUFFLED_ROW = {"phrases": "same model, audio and words shuffled by phrase", "seconds": "same model, audio and words shuffled in 1-s blocks"}

TABLE_SCALE = {"fgd": 10.0, "bc": 10.0, "diversity": 1.0}  # published tables (EMAGE, MAG): FGD x10, BC x10


@dataclasses.dataclass(frozen=True)
class EvalSetting:
    name: str
    sigma: float
    threshold: float = 0.3
    emage_offset: bool = True
    joints: tuple | None = None  # joints for Diversity and FGD; None = all 55


def _show_joints() -> tuple:

    return tuple(sorted(set(PART_JOINTS["upper"]) | set(PART_JOINTS["hands"])))


def setting(name: str) -> EvalSetting:
    if name == "beat2":
        return EvalSetting("beat2", sigma=0.3)
    if name == "show":
        return EvalSetting("show", sigma=0.5, joints=_show_joints())
    raise DataError(f"unknown evaluation setting {name!r}: use beat2 or show")


# ------------------------------------------------------------------------------------------ helpers
def _fgd_input(poses, es: EvalSetting) -> np.ndarray:
    r = poses_to_rot6d(poses)
    if es.joints is not None:
        keep = np.zeros(55, bool)
        keep[list(es.joints)] = True
        r = np.where(keep[None, :, None], r, np.asarray([1, 0, 0, 0, 1, 0], np.float32))
    return r.reshape(len(r), -1)


@dataclasses.dataclass
class Row:
    name: str
    motions: list  # per sequence: list of poses [T, 165] (one per sample)
    scored_against: str = "true audio"


# ------------------------------------------------------------------------------------------ main
def evaluate(checkpoint: str, cache_path: str, *, split: str = "test", evaluator: str | None = None, samples: int = 1,
             sampler=None, setting_name: str = "beat2", controls: bool = False, shuffle: str = "phrases", seed: int = 0,
             progress: bool = False) -> dict:
    """Metrics of ``checkpoint`` on ``split`` of the cache's corpus; returns the report dict (see ``write_report``)."""

    es = setting(setting_name)
    if shuffle not in SHUFFLED_ROW:
        raise ValueError(f"unknown shuffle {shuffle!r} for the control: use {' or '.join(SHUFFLED_ROW)}")
    cache = FeatureCache(cache_path)
    root = cache.manifest.get("selection", {}).get("root")
    if not root or not os.path.isdir(root):
        raise DataError(f"{cache_path}: the corpus it was prepared from ({root}) is not there; evaluation needs its wav and npz files")
    ids = cache.manifest["selection"]["splits"].get(split) or []
    if not ids:
        raise DataError(f"{cache_path}: no {split!r} sequences; splits: {sorted(cache.manifest['selection']['splits'])}")
    if evaluator is None:
        raise ModelFileError("evaluate needs --evaluator: a magjax train evaluator workdir or EMAGE's AESKConv_240_100.bin")
    fgd_net = load_evaluator(evaluator)
    run = load_run(checkpoint, ("mmag", "mtavae"), needs="evaluate takes a stage-1 (train vae) or stage-2 (train mmag) workdir")
    kind = run.kind

    corpus = Beat2Corpus(root)
    body = default_body_model()
    fk = lambda poses, betas, trans=None: joint_positions(body, poses, betas, trans)
    mean_vel = mean_joint_speed(corpus, "train", body)
    test = [corpus.load(i) for i in ids]
    gt = Row("ground truth", [[s.motion.poses] for s in test])
    rows: list[Row] = []
    extra: dict = {}
    if kind == "mmag":
        gen = Generator.from_run(run)
        sampler = sampler or SamplerConfig()
        method = Row("MAG (this checkpoint)", [])
        shuffled = Row(SHUFFLED_ROW[shuffle], [], "true audio")
        extra["shuffle"] = []  # per sequence: how its control was cut (phrases fall back to seconds)
        for s in tqdm(test, desc="generate", unit="seq", disable=not progress):
            method.motions.append([gen.generate(s.audio, speaker=s.speaker.index, words=s.words, seed=seed + k, sampler=sampler).poses
                                   for k in range(samples)])
            if controls:
                a, words, used = shuffle_audio(s.audio, s.words, how=shuffle, seed=seed)
                extra["shuffle"].append(used)
                shuffled.motions.append([gen.generate(a, speaker=s.speaker.index, words=words, seed=seed + k, sampler=sampler).poses
                                         for k in range(samples)])
        rows.append(method)
        if controls:
            rows.append(shuffled)
        extra["sampler"] = dataclasses.asdict(sampler)
    else:
        task, params = run.task, run.params
        extra["reconstruction"] = reconstruction_report(task, params, cache, split)
        rows.append(Row("reconstruction (this stage-1 checkpoint)", [[_reconstruct(task, params, s.motion)] for s in test]))
    if controls:
        rows += _baselines(corpus, test, seed, samples)
    rows.append(gt)

    gt_feats = np.concatenate([fgd_net(_fgd_input(m[0], es)) for m in gt.motions])
    report = {"checkpoint": os.path.abspath(checkpoint), "kind": kind, "cache": os.path.abspath(cache_path), "split": split,
              "setting": dataclasses.asdict(es), "evaluator": fgd_net.source, "samples": samples,
              "sequences": [s.id for s in test], "frames": [s.num_frames for s in test], "table_scale": TABLE_SCALE,
              "rows": [], **extra}
    for row in rows:
        bc_seq, joints_all, feats, coupling = [], [], [], []
        for s, motions in zip(test, row.motions):
            scores = []
            for poses in motions:
                j = fk(poses, s.motion.betas)
                coupling.append(wrist_loudness_correlation(j, s.audio))
                scores.append(beat_consistency(j, s.audio, mean_velocity=mean_vel, sigma=es.sigma, threshold=es.threshold,
                                               emage_offset=es.emage_offset))
                joints_all.append(j if es.joints is None else j[:, list(es.joints)])
                feats.append(fgd_net(_fgd_input(poses, es)))
            bc_seq.append(float(np.mean(scores)))
        fgd = frechet_distance(gt_feats, np.concatenate(feats))
        report["rows"].append({"name": row.name, "fgd": fgd, "bc": dataset_beat_consistency(bc_seq, report["frames"]),
                               "diversity": l1_diversity(joints_all), "bc_per_sequence": bc_seq,
                               "wrist_loudness_r": float(np.mean(coupling))})
    return report


def _reconstruct(task, params, motion):

    parts = motion_to_parts(default_body_model(), motion.poses, motion.trans, motion.betas)
    n = motion.num_frames // task.cfg.vae.stride * task.cfg.vae.stride
    x = {p: jnp.asarray(parts[p][None, :n]) for p in task.cfg.parts}
    out = task.model.apply({"params": params}, x, None)
    rot6d, _, _ = merge_parts({p: out[p]["recon"][0] for p in task.cfg.parts})
    return rot6d_to_poses(rot6d)


def _baselines(corpus, test, seed, samples: int = 1) -> list[Row]:
    """The still training mean pose, and random 64-frame windows of training motion strung together to each
    test sequence's length, ``samples`` independent draws per sequence (as many as the method's samples, so
    both rows pool the same number of frames into FGD: its estimate's bias falls with the pool's size)."""
    train = [s.motion.poses for s in corpus.sequences("train", audio=False, text=False)]
    r6 = np.concatenate([poses_to_rot6d(p) for p in train])

    mean_r6 = np.asarray(matrix_to_rot6d(rot6d_to_matrix(r6.mean(0))))  # Gram-Schmidt back onto SO(3)
    mean_pose = np.asarray(rot6d_to_axis_angle(mean_r6)).reshape(165)
    rng = np.random.default_rng(seed)

    def strung(num_frames):
        out, n = [], 0
        while n < num_frames:
            src = train[rng.integers(len(train))]
            a = rng.integers(0, max(len(src) - 64, 1))
            out.append(src[a : a + 64])
            n += len(out[-1])
        return np.concatenate(out)[:num_frames]

    windows = [[strung(s.num_frames) for _ in range(samples)] for s in test]
    return [Row("mean pose (training mean, held still)", [[np.tile(mean_pose, (s.num_frames, 1))] for s in test]),
            Row("random training windows (64 frames, strung together)", windows)]


# ------------------------------------------------------------------------------------------ output
def format_table(report: dict) -> str:
    sc = report["table_scale"]
    rec = report.get("reconstruction")
    head = (f"| method | FGD x{sc['fgd']:g} (lower is better) | BC x{sc['bc']:g} (higher) | Diversity (higher) "
            f"| wrist-loudness r (diagnostic) |")
    lines = [f"{report['kind']} checkpoint {report['checkpoint']}",
             f"{report['split']} split: {len(report['sequences'])} sequences, {sum(report['frames']) / FPS / 60:.1f} min; "
             f"setting {report['setting']['name']} (BC sigma {report['setting']['sigma']} s); samples per sequence {report['samples']}",
             f"FGD evaluator: {report['evaluator']}",
             "Scale: published tables print FGD x10 and BC x10 (EMAGE's and MAG's convention; raw values in the JSON).",
             "", head + (" Rec (rot6d MSE) |" if rec else ""), "|---|---|---|---|---|" + ("---|" if rec else "")]
    for r in report["rows"]:
        cells = [r['name'], f"{max(r['fgd'], 0.0) * sc['fgd']:.3f}", f"{r['bc'] * sc['bc']:.3f}", f"{r['diversity'] * sc['diversity']:.3f}",
                 f"{r.get('wrist_loudness_r', float('nan')):+.3f}"]
        if rec:
            cells.append(f"{rec['rec_mse']:.5f}" if r["name"].startswith("reconstruction") else "")
        lines.append("| " + " | ".join(cells) + " |")
    if rec:
        lines.append(f"Reconstruction: mean geodesic error per joint {rec['angle_deg']:.3f} deg; Rec (rot6d MSE) {rec['rec_mse']:.6f}")
    return "\n".join(lines)


def write_report(report: dict, out_dir: str) -> dict:
    """``out_dir``/evaluation.json, evaluation.md (the table) and evaluation.png (metric bars and per-sequence BC)."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {k: os.path.join(out_dir, f"evaluation.{k}") for k in ("json", "md", "png")}
    with open(paths["json"] + ".tmp", "w") as fh:
        json.dump(report, fh, indent=1)
    os.replace(paths["json"] + ".tmp", paths["json"])
    with open(paths["md"], "w") as fh:
        fh.write(format_table(report) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report["rows"]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    names = [r["name"] for r in rows]
    for ax, key, label in zip(axes[:3], ("fgd", "bc", "diversity"), ("FGD (raw)", "BC (raw)", "Diversity (L1div)")):
        ax.barh(range(len(rows)), [r[key] for r in rows], color=["C0"] + ["C7"] * (len(rows) - 2) + ["C2"])
        ax.set_yticks(range(len(rows)), names if ax is axes[0] else [""] * len(rows), fontsize=7)
        ax.set_title(label, fontsize=9)
        ax.invert_yaxis()
    for r in rows:
        axes[3].plot(r["bc_per_sequence"], marker="o", label=r["name"][:28])
    axes[3].set_title("BC per sequence", fontsize=9)
    axes[3].set_xticks(range(len(report["sequences"])), report["sequences"], rotation=45, fontsize=6)
    axes[3].legend(fontsize=5)
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths
