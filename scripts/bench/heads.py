"""The per-token head's process, side by side: MAR's DDPM against flow matching and MeanFlow
(``configs/mag_beat2.py:...,flow`` / ``,meanflow``),
each trained for the same steps from the same seeds over one stage 1, then sampled with each setting.

    python -m scripts.bench heads --demo demo_out [--seeds 3] [--steps 800] --json heads.json   # quality, tiny
    python -m scripts.bench heads --time [--seconds 60]                                         # time, paper size
    python -m scripts.bench heads --demo demo_out --quick                                       # CI smoke run

Quality (``--demo``: a ``magjax demo`` output; its cache, stage-1 run and FGD evaluator): for each training seed a
stage 2 per head process of the demo's config (``mag,tiny`` with the face when its stage 1 has one), trained into
``--runs`` (default DEMO/heads; re-runs reuse finished runs). Each setting's rows are ``magjax evaluate --controls``
on the held-out test split (one sample per sequence): FGD x10, BC x10 and its gap over the phrase-shuffled control,
wrist-loudness r, L1 diversity, lip-sync r where the model has a face, and the in-filling error of 1-s spans (mm,
the joints against the ground truth's, ``bench hints``) - each the mean ± standard error over the training seeds.

Time (``--time``): 60 s of synthetic speech -> a BEAT2 npz (``Generator.generate``, warm, features computed once
first) at the paper-size config with random weights (each process's head), per setting; and one window of the
jitted sampler against the torch reference sampler (eager, MAR's loop over the torch twins) on the same draws.
"""

from __future__ import annotations

import os
import tempfile
import time

from magjax.generation.sampling import SamplerConfig
from scripts.bench.timing import meta, topic_parser, warm_generate_s, write_json

#: (label, head process, sampler settings)
SETTINGS = (
    ("DDPM 50 steps (MAR's)", "ddpm", SamplerConfig()),
    ("flow, Euler 2 steps", "flow", SamplerConfig(diffusion_steps="2", method="euler")),
    ("flow, Euler 4 steps", "flow", SamplerConfig(diffusion_steps="4", method="euler")),
    ("flow, Euler 8 steps", "flow", SamplerConfig(diffusion_steps="8", method="euler")),
    ("flow, Euler 16 steps", "flow", SamplerConfig(diffusion_steps="16", method="euler")),
    ("flow, Heun 2 steps", "flow", SamplerConfig(diffusion_steps="2", method="heun")),
    ("flow, Heun 4 steps", "flow", SamplerConfig(diffusion_steps="4", method="heun")),
    ("flow, Euler 2 steps, 8 rounds", "flow", SamplerConfig(num_iter=8, diffusion_steps="2", method="euler")),
    ("flow, Euler 2 steps, 4 rounds", "flow", SamplerConfig(num_iter=4, diffusion_steps="2", method="euler")),
    ("DDPM 10 steps, 6 rounds (--preset live)", "ddpm", SamplerConfig(num_iter=6, diffusion_steps="10")),
    ("MeanFlow 1 step", "meanflow", SamplerConfig(diffusion_steps="1")),
    ("MeanFlow 2 steps", "meanflow", SamplerConfig(diffusion_steps="2")),
)
QUICK = ("DDPM 10 steps, 6 rounds (--preset live)", "flow, Euler 2 steps")  # --quick: one setting per process, cheap
KEYS = ("fgd", "bc", "bc_gap", "wrist_loudness_r", "diversity", "lip_sync_r", "infill_mm")


def train_runs(cache: str, vae: str, runs: str, seeds, steps: int, processes) -> dict:
    """{(process, seed): workdir}: a stage 2 per head process and training seed over the stage-1 run ``vae``."""
    from magjax.train.runs import train_stage
    from magjax.trained.load import load_codec

    face = ",face" if "face" in load_codec(vae, 0.0, 1.0).cfg.parts else ""
    out = {}
    for seed in seeds:
        for process in processes:
            work = os.path.join(runs, f"{process}_seed{seed}")
            spec = f"configs/mag_beat2.py:mag,tiny{face}{'' if process == 'ddpm' else ',' + process},steps={steps}"
            t0 = time.perf_counter()
            res = train_stage("mmag", spec, cache, work, vae=vae, devices=1, progress=False,
                              overrides=("--config.train.eval_every=0", f"--config.train.seed={seed}"))
            print(f"  {process} seed {seed}: step {res.step} ({res.source}) in {time.perf_counter() - t0:.0f} s", flush=True)
            out[process, seed] = work
    return out


def infill_mm(run: str, cache: str, sampler) -> float:
    """The mean joint error (mm) of 1-s spans regenerated between kept motion, over the test split (seed 0)."""
    from magjax.generation.generator import Generator
    from scripts.bench.hints import Bench, infilling

    b = Bench(cache, sampler, (0,))
    gen = Generator.load(run)
    free = {(i, s): b.joints(gen.generate(b.test[i].audio, speaker=b.test[i].speaker.index, seed=s, sampler=sampler).poses, b.test[i])
            for i, s in b.pairs()}
    row = infilling(b, gen, free, b.floor(gen), (1.0,), with_decode=False)["1 s"]
    return float(row["error_mm"]["offset"]["all"]["mean"])


def quality(runs: dict, cache: str, evaluator: str, settings, seeds) -> dict:
    """Per setting: each measure's mean ± SE over the training seeds (and the per-seed values)."""
    from magjax.eval.evaluate import SHUFFLED_ROW, evaluate
    from magjax.eval.hints import mean_se

    out = {}
    for label, process, scfg in settings:
        per_seed = []
        for seed in seeds:
            run = runs[process, seed]
            report = evaluate(run, cache, evaluator=evaluator, sampler=scfg, controls=True)
            rows = {r["name"]: r for r in report["rows"]}
            m, sh = rows["MAG (this checkpoint)"], rows[SHUFFLED_ROW["phrases"]]
            vals = {"fgd": 10 * m["fgd"], "bc": 10 * m["bc"], "bc_gap": 10 * (m["bc"] - sh["bc"]),
                    "wrist_loudness_r": m["wrist_loudness_r"], "diversity": m["diversity"],
                    "lip_sync_r": m.get("lip_sync_r", float("nan")), "infill_mm": infill_mm(run, cache, scfg)}
            per_seed.append(vals)
        stats = {k: dict(zip(("mean", "se"), mean_se([v[k] for v in per_seed]), strict=True)) for k in KEYS}
        out[label] = {"process": process, "sampler": scfg.describe(), "per_seed": per_seed, **stats}
        print("  " + " | ".join(f"{k} {stats[k]['mean']:.3f} ± {stats[k]['se']:.3f}" for k in KEYS) + f" | {label}", flush=True)
    return out


def time_settings(settings, size: str = "paper", seconds: float = 60.0) -> dict:
    """Warm wall seconds of ``Generator.generate`` on ``seconds`` of speech per setting, each head process's model
    at ``size`` with random weights, and one window, magjax's jitted sampler against the torch reference sampler
    (eager, MAR's visible-only encoder) on the same draws (the median of 3 each)."""
    from scripts.bench.fixtures import bench_generator, speech_wav
    from scripts.bench.sampling import first_window, jax_window_s, torch_window_s

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        audio = speech_wav(tmp, seconds)
        for process in sorted({s[1] for s in settings}, key=("ddpm", "flow", "meanflow").index):
            model, params, gen, label = bench_generator(size, os.path.join(tmp, process), process=process)
            gen.features(audio, int(seconds * 30))  # compiles the feature extractors' shapes for this length
            given = first_window(model, gen, audio)
            for name, p, scfg in settings:
                if p != process:
                    continue
                wall, t_jax, t_torch = warm_generate_s(gen, audio, scfg), jax_window_s(model, params, scfg, given), \
                    torch_window_s(model, params, scfg, given)
                out[name] = {"wall_s": round(wall, 2), "model": label, "window_s": round(t_jax, 3), "torch_window_s": round(t_torch, 3),
                             "vs_torch": round(t_torch / t_jax, 2)}
                print(f"  {wall:7.2f} s for {seconds:g} s; one window {t_jax:.3f} s, torch {t_torch:.3f} s ({t_torch / t_jax:.2f}x)  "
                      f"{name}  ({label})", flush=True)
    return out


def main(argv=None) -> int:
    p = topic_parser("heads", __doc__)
    p.add_argument("--demo", help="a magjax demo output folder: its cache, stage-1 run and FGD evaluator (quality)")
    p.add_argument("--cache", help="feature cache (default DEMO/cache)")
    p.add_argument("--vae", help="stage-1 run both heads train over (default DEMO/runs/vae)")
    p.add_argument("--evaluator", help="FGD evaluator run (default DEMO/runs/fgd_evaluator)")
    p.add_argument("--runs", help="where the stage-2 runs go (default DEMO/heads)")
    p.add_argument("--seeds", type=int, default=3, help="training seeds (each trains a DDPM and a flow stage 2)")
    p.add_argument("--steps", type=int, help="stage-2 training steps (default the demo's 800; 10 with --quick)")
    p.add_argument("--time", action="store_true", help="time each setting at paper size")
    p.add_argument("--seconds", type=float, default=60.0, help="speech timed per setting (--time)")
    p.add_argument("--quick", action="store_true", help="CI smoke run: one seed, two settings, 5 s timed at tiny size")
    p.add_argument("--only", nargs="+", metavar="LABEL", help="only these settings (their labels, as in the table)")
    p.add_argument("--json", help="write the results here too")
    args = p.parse_args(argv)
    demo = lambda *path: os.path.join(args.demo, *path) if args.demo else None
    cache, vae, evaluator = args.cache or demo("cache"), args.vae or demo("runs", "vae"), args.evaluator or demo("runs", "fgd_evaluator")
    quality_wanted = any((args.demo, args.cache, args.vae, args.evaluator))
    if quality_wanted and not (cache and vae and evaluator and (args.runs or args.demo)):
        p.error("quality needs --demo DIR, or --cache, --vae, --evaluator and --runs")
    if not quality_wanted and not args.time:
        p.error("give --demo DIR (quality), --time, or both")
    settings = [s for s in SETTINGS if s[0] in QUICK] if args.quick else list(SETTINGS)
    if args.only:
        unknown = set(args.only) - {s[0] for s in SETTINGS}
        if unknown:
            p.error(f"unknown settings {sorted(unknown)}; the labels: {', '.join(s[0] for s in SETTINGS)}")
        settings = [s for s in settings if s[0] in args.only]
    seeds = range(1 if args.quick else args.seeds)
    steps = args.steps or (10 if args.quick else 800)
    res: dict = {"meta": meta(steps=steps, seeds=list(seeds))}
    if quality_wanted:
        processes = sorted({s[1] for s in settings}, key=("ddpm", "flow", "meanflow").index)
        runs = train_runs(cache, vae, args.runs or demo("heads"), seeds, steps, processes)
        print("quality (tiny models, held-out synthetic test split; mean ± SE over training seeds):")
        res["quality"] = quality(runs, cache, evaluator, settings, seeds)
    if args.time:
        size, seconds = ("tiny", 5.0) if args.quick else ("paper", args.seconds)
        print(f"time for {seconds:g} s of speech ({size} size, warm):")
        res["time"] = {"size": size, "seconds": seconds, "settings": time_settings(settings, size, seconds)}
    write_json(args.json, res)
    return 0
