"""``magjax demo``: the main job on the built-in synthetic corpus, as far as the pipeline reaches.

Now: make the synthetic BEAT2-format corpus, read every sequence back through the BEAT2 reader, turn
one test sequence into per-part 6D rotations and back (forward kinematics, foot contact), prepare the
feature cache (the body and the face) and draw a training batch from the loader, train the stage-1 motion
VAE (tiny, four parts: EMAGE's upper, hands, lower and the face; no contrastive targets: the synthetic
corpus has no audio-text embedder) and report its test reconstruction, train stage 2 (MMAG, tiny) on it,
generate motion (body and face) for every held-out test wav, train an FGD evaluator and print the metric
table (the face's columns beside the body's, with the controls that tell whether the model listens),
and render a video with sound of the first test sequence next to its ground truth (the jaw drawn opening). Re-running reuses
the corpus, the cache, the trained checkpoints and the evaluation.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import imageio_ffmpeg
import jax
import numpy as np

from magjax.body import default_body_model, foot_contact, merge_parts, split_parts
from magjax.body.frames import joint_positions
from magjax.body.geometry import axis_angle_to_matrix, axis_angle_to_rot6d, geodesic_distance, rot6d_to_matrix
from magjax.core.conventions import FPS
from magjax.core.parts import SPLITS, as_spec
from magjax.data.cache import FeatureCache
from magjax.data.loader import train_batches
from magjax.data.prepare import prepare
from magjax.eval.evaluate import evaluate, format_table, write_report
from magjax.generation.generator import Generator
from magjax.generation.sampling import SamplerConfig
from magjax.output.render import render, still
from magjax.readers.beat2 import Beat2Corpus, save_motion
from magjax.readers.configs import Beat2DataConfig, PrepareConfig, SyntheticConfig
from magjax.readers.synthetic import CORPUS_VERSION, make_synthetic_corpus
from magjax.train.runs import train_stage
from magjax.trained.reconstruction import reconstruction_report


def _read(path: str) -> str:
    with open(path) as f:
        return f.read()


def _corpus(out: str, cfg: SyntheticConfig) -> tuple[str, bool]:
    root = os.path.join(out, "data")
    stamp = os.path.join(root, "README.txt")
    if os.path.exists(stamp):
        text = _read(stamp)
        if json.dumps(dataclasses.asdict(cfg)) in text and f"(corpus version {CORPUS_VERSION})" in text:
            return root, True
    make_synthetic_corpus(root, cfg)
    return root, False


# ``--quick``'s sizes, which scripts/bench/tables.py --quick and the test suite's runs share: a train step
# compiles with its run's step count (the learning-rate schedule), so equal counts share compiled programs.
QUICK_CORPUS = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0)  # 2 speakers x 3 clips of 12 s
QUICK_PREPARE = PrepareConfig(window=32, stride=16, n_mfcc=13)  # configs/prepare.py:tiny
QUICK_STEPS = {"vae": 60, "mmag": 60, "evaluator": 30}
QUICK_SAMPLER = SamplerConfig(num_iter=4, diffusion_steps="10")

NO_EVAL = ("--config.train.eval_every=0",)  # the demo's runs skip validation passes
DEVICES = 1  # the demo's tiny models train on one device: the same numbers on any machine, and on a CPU
#             forced to show several (XLA's fake host devices share the same cores) no slower


def run_demo(out: str = "demo_out", quick: bool = False) -> dict:
    """Run the demo; returns the report it also writes to ``<out>/report.json``."""
    t0 = time.perf_counter()
    cfg = QUICK_CORPUS if quick else SyntheticConfig()
    os.makedirs(out, exist_ok=True)
    root, reused = _corpus(out, cfg)
    print(f"[1/8] synthetic corpus (not BEAT2): {root} ({'reused' if reused else 'written'})")
    corpus = Beat2Corpus(root)
    rows = corpus.summary()
    total = sum(r["minutes"] for r in rows)
    print(f"[2/8] read back {sum(r['sequences'] for r in rows)} sequences, {total:.1f} min:")
    for r in rows:
        print(f"      {r['split']:<6} {r['speaker']:<10} {r['sequences']:>3} seq  {r['minutes']:5.1f} min  {r['words']:>5} words")
    seq = corpus.load(corpus.ids("test")[0])
    poses = seq.motion.poses.reshape(-1, 55, 3)
    rot6d = axis_angle_to_rot6d(poses)
    body = default_body_model()
    joints = joint_positions(body, seq.motion.poses, seq.motion.betas, seq.motion.trans)
    contact = foot_contact(joints)
    specs = tuple(as_spec(p) for p in SPLITS["emage_face"])
    parts = split_parts(rot6d, seq.motion.trans, contact, specs, seq.motion.expressions)
    merged = merge_parts(parts, specs)
    back = merged.rot6d
    err = geodesic_distance(rot6d_to_matrix(back), axis_angle_to_matrix(poses))
    keep = np.r_[0:23, 25:55]  # the eyes are in no part
    report = {
        "corpus": root,
        "sequences": sum(r["sequences"] for r in rows),
        "minutes": round(total, 2),
        "test_sequence": seq.id,
        "part_dims": {k: int(v.shape[-1]) for k, v in parts.items()},
        "part_roundtrip_max_error_deg": float(np.degrees(np.asarray(err)[:, keep].max())),
        "face_roundtrip_max_error": float(np.abs(np.asarray(merged.expressions) - seq.motion.expressions).max()),
        "foot_contact_fraction": float(np.asarray(contact).mean()),
        "wrist_height_range_m": float(np.ptp(np.asarray(joints)[:, 20:22, 1])),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    print(
        f"[3/8] {seq.id}: {seq.num_frames} frames -> parts {report['part_dims']}, round trip "
        f"{report['part_roundtrip_max_error_deg']:.1e} deg, feet in contact {100 * report['foot_contact_fraction']:.0f}% of frames"
    )
    cache = os.path.join(out, "cache")
    pcfg = QUICK_PREPARE if quick else PrepareConfig()
    pcfg = dataclasses.replace(pcfg, features=pcfg.features + ("face",))
    t1 = time.perf_counter()
    manifest = prepare(Beat2DataConfig(root=root), pcfg, cache, progress=False)
    fields = (*specs, "mfcc", "onset_amp", "word_ids")
    batch = next(train_batches(cache, "train", fields, 8, seed=0, process_index=0, process_count=1))
    report["cache"] = cache
    report["windows"] = {k: v["windows"] for k, v in manifest["splits"].items()}
    report["batch_shapes"] = {k: list(v.shape) for k, v in batch.items()}
    print(f"[4/8] feature cache {cache} in {time.perf_counter() - t1:.1f} s: windows {report['windows']}; "
          f"a batch: {report['batch_shapes']}")
    report["stage1"] = _train_stage1(cache, os.path.join(out, "runs", "vae"), quick)
    print(f"[5/8] stage 1 (VAE, tiny) {report['stage1']['workdir']}: {report['stage1']['steps']} steps, test reconstruction "
          f"{report['stage1']['test_angle_deg']:.2f} deg/joint (untrained {report['stage1']['untrained_angle_deg']:.1f})")
    report["stage2"] = _train_and_generate(root, cache, os.path.join(out, "runs"), os.path.join(out, "generated"), quick)
    print(f"[6/8] stage 2 (MMAG, tiny) {report['stage2']['workdir']}: {report['stage2']['steps']} steps; generated "
          f"{len(report['stage2']['outputs'])} test sequences into {os.path.join(out, 'generated')} "
          f"({report['stage2']['generate_seconds']:.1f} s)")
    report["evaluation"] = _evaluate(cache, os.path.join(out, "runs"), quick)
    print(f"[7/8] evaluation ({report['evaluation']['evaluator']}):")
    print(report["evaluation"]["table"])
    report["video"] = _render(report["stage2"]["outputs"][0], root, os.path.join(out, "video.mp4"), quick)
    print(f"[8/8] video with sound: {report['video']['path']} ({report['video']['seconds']:.1f} s, generated | ground truth)")
    report["seconds"] = round(time.perf_counter() - t0, 2)
    with open(os.path.join(out, "report.json"), "w") as fh:
        json.dump(report, fh, indent=1)
    print(f"report: {os.path.join(out, 'report.json')}  ({report['seconds']:.1f} s)")
    print(f"results: motions {os.path.join(out, 'generated')}/*.npz, metrics {report['evaluation']['json']}, video "
          f"{report['video']['path']}")
    print(f"in the browser: magjax view {report['video']['view']}")
    return report


def _evaluate(cache: str, runs: str, quick: bool) -> dict:

    ev = os.path.join(runs, "fgd_evaluator")
    steps = QUICK_STEPS["evaluator"] if quick else 300
    if not os.path.isdir(os.path.join(ev, "checkpoints")):
        train_stage("evaluator", f"configs/fgd_evaluator.py:tiny,steps={steps}", cache, ev, overrides=NO_EVAL, devices=DEVICES,
                    progress=False)
    target = os.path.join(runs, "mmag", "evaluation", "evaluation.json")
    if not os.path.exists(target):
        sampler = QUICK_SAMPLER if quick else SamplerConfig()
        write_report(evaluate(os.path.join(runs, "mmag"), cache, evaluator=ev, sampler=sampler, controls=True),
                     os.path.dirname(target))
    with open(target) as fh:
        report = json.load(fh)
    keys = ("fgd", "bc", "diversity", "wrist_loudness_r", "face_coef_mse", "face_coef_lvd", "lip_sync_r")
    return {"evaluator": report["evaluator"], "json": target, "rows": {r["name"]: {k: r.get(k) for k in keys} for r in report["rows"]},
            "table": format_table(report)}


def _render(generated: str, root: str, out: str, quick: bool) -> dict:

    clip = os.path.splitext(os.path.basename(generated))[0]
    gt = os.path.join(root, "smplxflame_30", f"{clip}.npz")
    still_png = os.path.splitext(out)[0] + "_still.png"
    view = f"{generated} {gt} --audio {os.path.join(root, 'wave16k', clip + '.wav')} --names 'generated,ground truth'"
    if os.path.exists(out) and os.path.exists(still_png) and os.path.getmtime(out) >= os.path.getmtime(generated):
        frames, seconds = imageio_ffmpeg.count_frames_and_secs(out)
        return {"path": out, "frames": frames, "seconds": frames / FPS, "audio": True, "still": still_png, "reused": True,
                "view": view}
    info = render(generated, out, audio=os.path.join(root, "wave16k", f"{clip}.wav"), compare=gt, size=160 if quick else 320,
                  max_seconds=3.0 if quick else None)
    info["still"] = still(generated, still_png, t=2.0, compare=gt, size=160 if quick else 320)
    info["view"] = view
    return info


def _train_stage1(cache: str, workdir: str, quick: bool) -> dict:
    steps = QUICK_STEPS["vae"] if quick else 1500  # the tiny config's steps: past the hands VAE's reconstruction plateau
    out = train_stage("vae", f"configs/mtavae_beat2.py:vae,tiny,face,steps={steps}", cache, workdir, overrides=NO_EVAL,
                      devices=DEVICES, progress=False)
    scores = os.path.join(workdir, "demo_reconstruction.json")  # the scores of this trained step, kept for re-runs
    if out.source != "scratch" and os.path.exists(scores):
        with open(scores) as fh:
            kept = json.load(fh)
        if kept.get("steps") == out.step:
            return {**kept, "reused": True}
    fc = FeatureCache(cache)
    untrained = jax.jit(out.task.init_params)(jax.random.key(0), {p: fc.array("train", p)[None, :32] for p in out.task.cfg.parts})
    result = {"workdir": workdir, "steps": out.step,
              "test_angle_deg": reconstruction_report(out.task.cfg, out.params, fc)["angle_deg"],
              "untrained_angle_deg": reconstruction_report(out.task.cfg, untrained, fc)["angle_deg"]}
    with open(scores, "w") as fh:
        json.dump(result, fh)
    return result


def _train_and_generate(root: str, cache: str, runs: str, out_dir: str, quick: bool) -> dict:
    steps = QUICK_STEPS["mmag"] if quick else 800  # from ~800 steps the tiny model follows the audio
    workdir = os.path.join(runs, "mmag")
    out = train_stage("mmag", f"configs/mag_beat2.py:mag,tiny,face,steps={steps}", cache, workdir, overrides=NO_EVAL,
                      vae=os.path.join(runs, "vae"), devices=DEVICES, progress=False)
    corpus = Beat2Corpus(root)
    outputs = [os.path.join(out_dir, f"{clip}.npz") for clip in corpus.ids("test")]
    stamp = os.path.join(out_dir, "checkpoint_step.txt")  # which trained step the outputs came from
    if out.source != "scratch" and all(map(os.path.exists, outputs)) and os.path.exists(stamp) and _read(stamp) == str(out.step):
        return {"workdir": workdir, "steps": out.step, "outputs": outputs, "generate_seconds": 0.0, "reused": True}
    gen = Generator.load(workdir)
    sampler = QUICK_SAMPLER if quick else SamplerConfig()
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.perf_counter()
    for clip, path in zip(corpus.ids("test"), outputs, strict=True):
        seq = corpus.load(clip)
        save_motion(path, gen.generate(seq.audio, speaker=seq.speaker.index, words=seq.words, sampler=sampler))
    with open(stamp, "w") as fh:
        fh.write(str(out.step))
    return {"workdir": workdir, "steps": out.step, "outputs": outputs, "generate_seconds": round(time.perf_counter() - t0, 2)}
