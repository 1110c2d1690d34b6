"""``magjax evaluate``: the field's metrics for a trained checkpoint on a cache's test split.

Protocols for stage 2 (``protocol=``), both over every test sequence, one sample each by default:
* ``emage`` (default; EMAGE's original test loop, ``emage_trainer.py::_g_test``/``test``): a sequence is cut
  to whole seconds of both its motion and its audio, then to a multiple of 8 frames (T); the long-form
  sampler runs rounds = (T - s) // (L - s) windows of L = 64 frames with s = 4 seed frames carried over, the
  first window seeded by the ground truth's first s frames, and 60 * rounds + 4 frames are scored, the
  ground truth cut to the same length (the tail is not generated).
* ``full``: every frame of the sequence is generated (the last partial window too) and scored; the first
  window starts from the rest pose, as ``magjax generate`` does from audio alone.
Stage-1 checkpoints reconstruct the whole sequences (encode-decode with the latent mean) and add Rec.

Metrics (EMAGE's, beat2_emage.md sections 5-6):
* FGD: evaluator features of whole sequences (cut to a multiple of 32 frames), 55-joint rot6d with the
  root orientation and no translation, pooled over all sequences for ground truth and for the method.
* BC: forward kinematics with the sequence's betas and zero translation; mean joint speeds from the
  training split (with translation, as EMAGE's ``mean_vel_smplxflame_30.npy``); dataset BC weighted by
  T - 120. Recipes (``setting``): ``beat2`` is EMAGE's original (sigma 0.3 s, threshold 0.3, its 60-frame
  index offset, onsets from 2 s in up to the motion's end or 2 s before the wav file's end, whichever
  comes first, on the wav read through librosa's 22 050 Hz default and back to 16 kHz); ``beat2-new`` is
  EMAGE's newer evaluation tools (threshold 0.1, onsets up to (T - 60) / 30 s, the wav as stored, root,
  jaw and eyes zeroed for forward kinematics); ``show`` is TalkSHOW's (below).
* Diversity: EMAGE's L1div over the 55 joints of the method's motion (the same positions as BC).
* wrist-loudness r: magjax's frame-by-frame audio-motion coupling diagnostic
  (``metrics.wrist_loudness_correlation``), reported next to the literature metrics, never instead.
* ``setting="show"``: TalkSHOW's evaluation (upper body and hands): BC sigma 0.5 s, Diversity over the
  upper-body and hand joints, FGD on rot6d with the lower body and root set to identity.

Every per-sequence model computation runs in a bounded set of compiled shapes: the window sampler at
one window shape; the stage-1 encoders and decoders and the FGD evaluator on sequences padded (masked)
to multiples of 256 or 512 frames, in batches; forward kinematics and rotation conversions in fixed
chunks of frames (``magjax.core.buckets``, ``magjax.body.frames``).

The face (a model with a part holding the expression coefficients, e.g. ``parts=emage_face``): EMAGE's face
MSE and LVD on SMPL-X vertices posed by the jaw and expressions alone with ``smplx_model`` given, the same
errors over the jaw's axis-angle and the 100 coefficients always, and lip sync (the jaw's opening against the
audio's loudness; ``magjax.eval.face``), in every row.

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
import time

import numpy as np

from magjax.body import default_body_model, motion_to_parts
from magjax.body.frames import joint_positions, poses_to_rot6d
from magjax.body.geometry import matrix_to_rot6d, rot6d_to_axis_angle, rot6d_to_matrix
from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError, InputError, ModelFileError
from magjax.core.parts import PARTS, holder
from magjax.data.cache import FeatureCache
from magjax.eval import face as face_metrics
from magjax.eval.evaluator import load_evaluator
from magjax.eval.metrics import (
    beat_consistency,
    dataset_beat_consistency,
    frechet_distance,
    l1_diversity,
    load_audio_like_emage,
    mean_joint_speed,
    wrist_loudness_correlation,
)
from magjax.eval.shuffle import shuffle as shuffle_audio
from magjax.generation.generator import BATCH_SIZE, Generator, Request, parts_to_poses
from magjax.generation.sampling import SamplerConfig
from magjax.readers.beat2 import Beat2Corpus
from magjax.trained.load import load_codec, read_kind
from magjax.trained.reconstruction import reconstruct_sequences, reconstruction_report

# the control row's name for each ``shuffle``
SHUFFLED_ROW = {"phrases": "same model, audio and words shuffled by phrase",
                "seconds": "same model, audio and words shuffled in 1-s blocks"}

TABLE_SCALE = {"fgd": 10.0, "bc": 10.0, "diversity": 1.0}  # published tables (EMAGE, MAG): FGD x10, BC x10


@dataclasses.dataclass(frozen=True)
class EvalSetting:
    """A metric recipe. ``bc_audio_end``: ``metrics.AUDIO_ENDS``; ``bc_audio``: ``emage`` (the wav read as
    EMAGE's original evaluation reads it, through 22 050 Hz) or ``stored`` (its 16 kHz samples);
    ``fk_zero_root``: BC and Diversity positions with the root, jaw and eyes zeroed (EMAGE's newer tools)."""

    name: str
    sigma: float
    threshold: float = 0.3
    emage_offset: bool = True
    joints: tuple | None = None  # joints for Diversity and FGD; None = all 55
    bc_audio_end: str = "file"
    bc_audio: str = "emage"
    fk_zero_root: bool = False


SETTINGS = ("beat2", "beat2-new", "show")
PROTOCOLS = ("emage", "full")
BC_AUDIO = ("emage", "stored")


def _show_joints() -> tuple:

    return tuple(sorted(set(PARTS["upper"].joints) | set(PARTS["hands"].joints)))


def setting(name: str, bc_audio: str | None = None) -> EvalSetting:
    """The recipe ``name`` (``SETTINGS``); ``bc_audio`` overrides how BC reads the wav (``BC_AUDIO``)."""
    if name == "beat2":
        es = EvalSetting("beat2", sigma=0.3)
    elif name == "beat2-new":
        es = EvalSetting("beat2-new", sigma=0.3, threshold=0.1, bc_audio_end="margin", bc_audio="stored", fk_zero_root=True)
    elif name == "show":
        es = EvalSetting("show", sigma=0.5, joints=_show_joints())
    else:
        raise DataError(f"unknown evaluation setting {name!r}: use {', '.join(SETTINGS)}")
    if bc_audio is not None:
        if bc_audio not in BC_AUDIO:
            raise DataError(f"unknown BC audio reading {bc_audio!r}: use {' or '.join(BC_AUDIO)}")
        es = dataclasses.replace(es, bc_audio=bc_audio)
    return es


def scored_frames(num_frames: int, audio_samples: int, *, protocol: str, length: int = 64, n_seed: int = 4) -> int:
    """How many frames of a test sequence a protocol generates and scores (``PROTOCOLS``; module docstring).

    ``emage``: T = 30 * min(whole seconds of motion, of audio), cut to a multiple of 8; then
    (T - n_seed) // (length - n_seed) windows of ``length`` frames with ``n_seed`` carried over."""
    if protocol == "full":
        return num_frames
    if protocol != "emage":
        raise DataError(f"unknown protocol {protocol!r}: use {' or '.join(PROTOCOLS)}")
    t = FPS * min(audio_samples // SAMPLE_RATE, num_frames // FPS)
    t -= t % 8
    hop = length - n_seed
    rounds = (t - n_seed) // hop
    return rounds * hop + n_seed if rounds >= 1 else 0


# ------------------------------------------------------------------------------------------ helpers
def _fgd_input(poses, es: EvalSetting) -> np.ndarray:
    r = poses_to_rot6d(poses)
    if es.joints is not None:
        keep = np.zeros(55, bool)
        keep[list(es.joints)] = True
        r = np.where(keep[None, :, None], r, np.asarray([1, 0, 0, 0, 1, 0], np.float32))
    return r.reshape(len(r), -1)


@dataclasses.dataclass
class TableRow:
    """One row of the table being scored: its name, per sequence the poses of each sample [T, 165] (and expressions [T,
    100] with a face), and which audio BC scores it against."""

    name: str
    motions: list  # per sequence: list of poses [T, 165] (one per sample)
    scored_against: str = "true audio"
    faces: list | None = None  # per sequence: list of expression coefficients [T, 100] (one per sample), with a face


# ------------------------------------------------------------------------------------------ main
def evaluate(checkpoint: str, cache_path: str, *, split: str = "test", evaluator: str | None = None, samples: int = 1,
             sampler=None, setting_name: str = "beat2", protocol: str = "emage", bc_audio: str | None = None,
             controls: bool = False, shuffle: str = "phrases", seed: int = 0, batch_size: int = BATCH_SIZE,
             progress: bool = False, generate=None, hint=None, smplx_model: str | None = None) -> dict:
    """Metrics of ``checkpoint`` on ``split`` of the cache's corpus; returns the report dict (see ``write_report``).

    ``setting_name``: the metric recipe (``SETTINGS``); ``protocol``: which frames stage 2 generates and
    scores (``PROTOCOLS``; stage 1 always scores every frame); ``bc_audio``: overrides how BC reads the wav.
    ``generate(gen, requests, sampler) -> [Motion]``: how stage 2 turns the ``Request``s into motion
    (default ``gen.generate_many``, batched; ``magjax.generation.stream.generate_live`` scores the live path).
    ``hint(gen, sequence, n_frames) -> Hint | None``: a gesture hint for each test sequence's requests, its
    shuffled-audio control's too (the same kept motion under other speech: do the free parts listen?).
    ``smplx_model``: an SMPL-X model file for the face's vertex errors (a model with a face part; module docstring).
    Three phases: the inputs checked and the test split read (``_test_split``), the rows' motions (stage 2
    generated by ``_generated_rows``, or stage 1 reconstructed; the controls), each row scored (``_score``)."""
    es = setting(setting_name, bc_audio)
    if protocol not in PROTOCOLS:
        raise DataError(f"unknown protocol {protocol!r}: use {' or '.join(PROTOCOLS)}")
    if shuffle not in SHUFFLED_ROW:
        raise ValueError(f"unknown shuffle {shuffle!r} for the control: use {' or '.join(SHUFFLED_ROW)}")
    cache = FeatureCache(cache_path)
    root, ids = _split_of(cache, cache_path, split)
    if evaluator is None:
        raise InputError("evaluate needs {evaluator}: a magjax train evaluator workdir or EMAGE's AESKConv_240_100.bin", "evaluator")
    fgd_net = load_evaluator(evaluator)
    kind, _ = read_kind(checkpoint)
    if kind not in ("mmag", "mtavae"):
        raise ModelFileError(f"{checkpoint}: a {kind!r} checkpoint; evaluate takes a stage-1 (train vae) or stage-2 (train mmag) workdir")
    gen = Generator.load(checkpoint) if kind == "mmag" else None
    stage1 = None if kind == "mmag" else load_codec(checkpoint, 0.0, 1.0)  # stage 1 is judged by its reconstruction
    if kind != "mmag":
        protocol = "full"
    specs = gen.model.codec.specs if kind == "mmag" else stage1.cfg.specs
    has_face = holder(specs, "expressions") is not None
    mesh = face_metrics.FaceMesh(smplx_model) if has_face and smplx_model else None

    t_start = time.perf_counter()
    corpus = Beat2Corpus(root)
    test = [corpus.load(i) for i in ids]
    L, n_seed = (gen.model.length, gen.model.seed_frames) if kind == "mmag" else (64, 4)
    frames = _scored(test, protocol, L, n_seed)
    gt = TableRow("ground truth", [[s.motion.poses[:n]] for s, n in zip(test, frames, strict=True)],
                  faces=[[s.motion.expressions[:n]] for s, n in zip(test, frames, strict=True)])
    extra: dict = {}
    generation_s = 0.0
    if kind == "mmag":
        t0 = time.perf_counter()
        sampler = sampler or SamplerConfig()
        rows = _generated_rows(gen, test, frames, protocol=protocol, controls=controls, shuffle=shuffle,
                               seed=seed, samples=samples, sampler=sampler, batch_size=batch_size, progress=progress, hint=hint,
                               generate=generate, extra=extra)
        generation_s = time.perf_counter() - t0
        extra["sampler"] = dataclasses.asdict(sampler)
        extra["window"] = {"length": L, "seed_frames": n_seed, "first_window_seed": "ground truth" if protocol == "emage" else "rest pose"}
    else:
        extra["reconstruction"] = reconstruction_report(stage1.cfg, stage1.params, cache, split)
        recon = _reconstruct(stage1.cfg, stage1.params, test)
        rows = [TableRow("reconstruction (this stage-1 checkpoint)", [[p] for p, _ in recon], faces=[[e] for _, e in recon])]
    if controls:
        rows += _baselines(corpus, test, seed, samples, frames)
    rows.append(gt)

    report = {"checkpoint": os.path.abspath(checkpoint), "kind": kind, "cache": os.path.abspath(cache_path), "split": split,
              "setting": dataclasses.asdict(es), "protocol": protocol, "evaluator": fgd_net.source, "samples": samples,
              "sequences": [s.id for s in test], "frames": frames, "frames_in_files": [s.num_frames for s in test],
              "table_scale": TABLE_SCALE, "rows": [], **extra}
    if has_face:
        report["face"] = {"space": "vertices" if mesh else "coefficients", "smplx_model": mesh.source if mesh else None,
                          "table_scale": face_metrics.TABLE_SCALE}
    report["rows"] = _score(rows, gt, test, frames, corpus, es, fgd_net)
    if has_face:
        _score_face(report["rows"], rows, gt, test, mesh)
    total = time.perf_counter() - t_start
    report["timing"] = {"generation_s": round(generation_s, 2), "scoring_s": round(total - generation_s, 2)}
    return report


def _split_of(cache: FeatureCache, cache_path: str, split: str) -> tuple[str, list]:
    """(the corpus root, the split's sequence ids) of the cache; both must exist."""
    root = cache.manifest.get("selection", {}).get("root")
    if not root or not os.path.isdir(root):
        raise DataError(f"{cache_path}: the corpus it was prepared from ({root}) is not there; evaluation needs its wav and npz files")
    ids = cache.manifest["selection"]["splits"].get(split) or []
    if not ids:
        raise DataError(f"{cache_path}: no {split!r} sequences; splits: {sorted(cache.manifest['selection']['splits'])}")
    return root, ids


def _scored(test, protocol: str, length: int, n_seed: int) -> list[int]:
    """Frames scored per test sequence under ``protocol``; each must leave BC more than its 2-s margins."""
    frames = [scored_frames(s.num_frames, len(s.audio), protocol=protocol, length=length, n_seed=n_seed) for s in test]
    for s, n in zip(test, frames, strict=True):
        if n < 2 * 60 + 1:
            raise DataError(f"{s.id}: {s.num_frames} frames and {len(s.audio) / SAMPLE_RATE:.1f} s of audio leave {n} frames to score "
                            f"under the {protocol} protocol; BC needs more than 4 s (2 s margins): use longer test sequences")
    return frames


def _generated_rows(gen: Generator, test, frames, *, protocol, controls, shuffle, seed, samples, sampler, batch_size, progress,
                    generate, extra: dict, hint=None) -> list[TableRow]:
    """Stage 2's row (and, with ``controls``, its shuffled-audio control): every (row, sequence, sample) one
    request, all through the batched sampler (or ``generate``)."""
    L, n_seed = gen.model.length, gen.model.seed_frames
    method = TableRow("MAG (this checkpoint)", [])
    shuffled = TableRow(SHUFFLED_ROW[shuffle], [], "true audio")
    extra["shuffle"] = []  # per sequence: how its control was cut (phrases fall back to seconds)
    requests, slots = [], []
    for si, (s, n) in enumerate(zip(test, frames, strict=True)):
        seed_tokens = None
        if protocol == "emage":  # the first window seeded by the ground truth's first frames
            parts = gen.motion_parts(s.motion)
            seed_tokens = gen.encode({p: v[:, :L] for p, v in parts.items()})[0, :n_seed]
        given = None if hint is None else hint(gen, s, n)
        inputs = [(method, s.audio, s.words)]
        if controls:
            a, words, used = shuffle_audio(s.audio, s.words, how=shuffle, seed=seed)
            extra["shuffle"].append(used)
            inputs.append((shuffled, a, words))
        for row, a, words in inputs:
            for k in range(samples):
                requests.append(Request([a], len(a), s.speaker.index, words, seed + k, seed_tokens=seed_tokens, n_frames=n, hint=given))
                slots.append((row, si))
    for row in (method, shuffled):
        row.motions, row.faces = [[] for _ in test], [[] for _ in test]
    motions = gen.generate_many(requests, sampler=sampler, batch_size=batch_size, progress=progress) if generate is None \
        else generate(gen, requests, sampler)
    for (row, si), m in zip(slots, motions, strict=True):
        row.motions[si].append(m.poses)
        row.faces[si].append(m.expressions)
    return [method, shuffled] if controls else [method]


def _score(rows: list[TableRow], gt: TableRow, test, frames, corpus, es, fgd_net) -> list[dict]:
    """FGD against the ground truth's features, dataset BC, L1 diversity and the wrist-loudness correlation of each row."""
    body = default_body_model()
    mean_vel = mean_joint_speed(corpus, "train", body)

    def positions(poses, s):
        if es.fk_zero_root:
            poses = np.array(poses, np.float32)
            poses[:, 0:3] = 0.0
            poses[:, 66:75] = 0.0
        return joint_positions(body, poses, s.motion.betas)

    bc_audio_of = [load_audio_like_emage(corpus.path("audio", s.id)) if es.bc_audio == "emage" else s.audio for s in test]
    gt_feats = np.concatenate(fgd_net.features([_fgd_input(m[0], es) for m in gt.motions]))
    out = []
    for row in rows:
        bc_seq, joints_all, coupling = [], [], []
        for s, motions, bc_audio_s in zip(test, row.motions, bc_audio_of, strict=True):
            scores = []
            for poses in motions:
                j = positions(poses, s)
                coupling.append(wrist_loudness_correlation(j, s.audio))
                scores.append(beat_consistency(j, bc_audio_s, mean_velocity=mean_vel, sigma=es.sigma, threshold=es.threshold,
                                               emage_offset=es.emage_offset, audio_end=es.bc_audio_end))
                joints_all.append(j if es.joints is None else j[:, list(es.joints)])
            bc_seq.append(float(np.mean(scores)))
        feats = fgd_net.features([_fgd_input(poses, es) for motions in row.motions for poses in motions])
        out.append({"name": row.name, "fgd": frechet_distance(gt_feats, np.concatenate(feats)),
                    "bc": dataset_beat_consistency(bc_seq, frames), "diversity": l1_diversity(joints_all), "bc_per_sequence": bc_seq,
                    "wrist_loudness_r": float(np.mean(coupling))})
    return out


def _score_face(out: list[dict], rows: list[TableRow], gt: TableRow, test, mesh) -> None:
    """Adds each row's face errors against the ground truth (``face_coef_mse`` / ``face_coef_lvd`` over the jaw's
    axis-angle and the coefficients; ``face_vertex_mse`` / ``face_vertex_lvd`` with ``mesh``), frames and samples
    weighted alike, its lip sync against the true audio (``lip_sync_r``, the mean over sequences and samples), and
    the coefficient errors and lip sync of each sequence (``face_per_sequence``, its samples' mean)."""
    gt_params = [face_metrics.face_params(m[0], f[0]) for m, f in zip(gt.motions, gt.faces, strict=True)]
    gt_verts = [mesh.vertices(m[0], f[0], s.motion.betas) for m, f, s in zip(gt.motions, gt.faces, test, strict=True)] if mesh else None
    for o, row in zip(out, rows, strict=True):
        coef, vert, sync, per_seq = [], [], [], []
        faces = row.faces or [[None] * len(m) for m in row.motions]
        for si, (s, motions, exprs) in enumerate(zip(test, row.motions, faces, strict=True)):
            seq = []
            for poses, e in zip(motions, exprs, strict=True):
                n = len(poses)
                coef.append((n, face_metrics.mse_lvd(face_metrics.face_params(poses, e), gt_params[si])))
                if mesh:
                    e = np.zeros((n, 100), np.float32) if e is None else e
                    vert.append((n, face_metrics.mse_lvd(mesh.vertices(poses, e, s.motion.betas), gt_verts[si])))
                sync.append(face_metrics.lip_sync(poses, s.audio))
                seq.append((*coef[-1][1], sync[-1]))
            per_seq.append(dict(zip(("face_coef_mse", "face_coef_lvd", "lip_sync_r"), np.mean(seq, axis=0).tolist(), strict=True)))
        weighted = lambda xs, k: float(sum(n * v[k] for n, v in xs) / sum(n for n, _ in xs))
        o.update(face_coef_mse=weighted(coef, 0), face_coef_lvd=weighted(coef, 1), lip_sync_r=float(np.mean(sync)),
                 face_per_sequence=per_seq)
        if mesh:
            o.update(face_vertex_mse=weighted(vert, 0), face_vertex_lvd=weighted(vert, 1))


def _reconstruct(cfg, params, test) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stage-1 encode-decode of each test sequence: (poses [T', 165], expressions [T', 100]) (T' = T cut to the
    VAE's stride; the coefficients zero unless a part holds them)."""
    body = default_body_model()
    face = holder(cfg.specs, "expressions") is not None
    parts = [motion_to_parts(body, s.motion.poses, s.motion.trans, s.motion.betas, s.motion.expressions if face else None,
                             parts=cfg.specs) for s in test]
    out = reconstruct_sequences(cfg, params, parts)
    recon = [parts_to_poses({p: o[p]["recon"] for p in cfg.parts}, cfg.specs) for o in out]
    return [(poses, expressions) for poses, _, expressions in recon]


def _baselines(corpus, test, seed, samples: int = 1, frames=None) -> list[TableRow]:
    """The still training mean pose, and random 64-frame windows of training motion strung together to each
    test sequence's scored length (``frames``; default the whole sequence), ``samples`` independent draws per sequence (as many as the
    method's samples, so
    both rows pool the same number of frames into FGD: its estimate's bias falls with the pool's size)."""
    seqs = list(corpus.sequences("train", audio=False, text=False))
    train = [s.motion.poses for s in seqs]
    train_faces = [s.motion.expressions for s in seqs]
    r6 = np.concatenate([poses_to_rot6d(p) for p in train])
    mean_face = np.concatenate(train_faces).mean(0).astype(np.float32)

    mean_r6 = np.asarray(matrix_to_rot6d(rot6d_to_matrix(r6.mean(0))))  # Gram-Schmidt back onto SO(3)
    mean_pose = np.asarray(rot6d_to_axis_angle(mean_r6)).reshape(165)
    rng = np.random.default_rng(seed)

    def strung(num_frames):
        out, faces, n = [], [], 0
        while n < num_frames:
            k = rng.integers(len(train))
            a = rng.integers(0, max(len(train[k]) - 64, 1))
            out.append(train[k][a : a + 64])
            faces.append(train_faces[k][a : a + 64])
            n += len(out[-1])
        return np.concatenate(out)[:num_frames], np.concatenate(faces)[:num_frames]

    frames = [s.num_frames for s in test] if frames is None else frames
    windows = [[strung(n) for _ in range(samples)] for n in frames]
    return [TableRow("mean pose (training mean, held still)", [[np.tile(mean_pose, (n, 1))] for n in frames],
                     faces=[[np.tile(mean_face, (n, 1))] for n in frames]),
            TableRow("random training windows (64 frames, strung together)", [[p for p, _ in w] for w in windows],
                     faces=[[f for _, f in w] for w in windows])]


# ------------------------------------------------------------------------------------------ output
def format_table(report: dict) -> str:
    """The report as the printed table: the paper's layout (FGD and BC x10, stated), the controls, the face's columns
    and stage 1's reconstruction where present."""
    sc = report["table_scale"]
    rec = report.get("reconstruction")
    face = report.get("face")
    head = (f"| method | FGD x{sc['fgd']:g} (lower is better) | BC x{sc['bc']:g} (higher) | Diversity (higher) "
            f"| wrist-loudness r (diagnostic) |")
    lines = [f"{report['kind']} checkpoint {report['checkpoint']}",
             f"{report['split']} split: {len(report['sequences'])} sequences, {sum(report['frames']) / FPS / 60:.1f} min; "
             f"setting {report['setting']['name']} (BC sigma {report['setting']['sigma']} s, threshold {report['setting']['threshold']}, "
             f"onsets to the {report['setting']['bc_audio_end']} end, wav read {report['setting']['bc_audio']}); "
             f"protocol {report.get('protocol', 'full')} ({sum(report['frames'])} of "
             f"{sum(report.get('frames_in_files', report['frames']))} "
             f"frames scored); samples per sequence {report['samples']}",
             f"FGD evaluator: {report['evaluator']}",
             "Scale: published tables print FGD x10 and BC x10 (EMAGE's and MAG's convention; raw values in the JSON).",
             "", head + _face_head(face) + (" Rec (rot6d MSE) |" if rec else ""),
             "|---|---|---|---|---|" + "---|" * len(_face_cells(face, {})) + ("---|" if rec else "")]
    for r in report["rows"]:
        cells = [r['name'], f"{max(r['fgd'], 0.0) * sc['fgd']:.3f}", f"{r['bc'] * sc['bc']:.3f}", f"{r['diversity'] * sc['diversity']:.3f}",
                 f"{r.get('wrist_loudness_r', float('nan')):+.3f}", *_face_cells(face, r)]
        if rec:
            cells.append(f"{rec['rec_mse']:.5f}" if r["name"].startswith("reconstruction") else "")
        lines.append("| " + " | ".join(cells) + " |")
    if face:
        lines.append("Face: " + (f"EMAGE's vertex MSE x1e8 and LVD x1e5 on {face['smplx_model']} (jaw and expressions only, the ground "
                                 "truth's betas), " if face["space"] == "vertices" else "no --smplx-model: ")
                     + "MSE and LVD over the jaw's axis-angle and the 100 expression coefficients; lip-sync r: the jaw's opening "
                       "against the true audio's loudness")
    if rec:
        lines.append(f"Reconstruction: mean geodesic error per joint {rec['angle_deg']:.3f} deg; Rec (rot6d MSE) {rec['rec_mse']:.6f}")
    return "\n".join(lines)


def _face_head(face) -> str:
    if not face:
        return ""
    vert = " face MSE x1e8 (lower) | LVD x1e5 (lower) |" if face["space"] == "vertices" else ""
    return vert + " face MSE, coefficients (lower) | LVD, coefficients (lower) | lip-sync r (higher) |"


def _face_cells(face, r: dict) -> list[str]:
    if not face:
        return []
    cells = [f"{r['face_vertex_mse'] * 1e8:.3f}", f"{r['face_vertex_lvd'] * 1e5:.3f}"] if face["space"] == "vertices" and r else \
        ["", ""] if face["space"] == "vertices" else []
    return cells + ([f"{r['face_coef_mse']:.4f}", f"{r['face_coef_lvd']:.4f}", f"{r['lip_sync_r']:+.3f}"] if r else ["", "", ""])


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
    for ax, key, label in zip(axes[:3], ("fgd", "bc", "diversity"), ("FGD (raw)", "BC (raw)", "Diversity (L1div)"), strict=True):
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
