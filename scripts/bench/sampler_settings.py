"""Speed against quality of the stage-2 sampler's settings: DDPM 50 / DDIM 25 / DDIM 10 diffusion steps
x 16 / 8 unmasking rounds, and the live preset (DDPM 10 x 6 rounds).

    python -m scripts.bench sampler_settings --demo demo_out                 # time and quality, every setting
    python -m scripts.bench sampler_settings --demo demo_out --skip-time     # quality only (minutes, not ten)
    python -m scripts.bench sampler_settings --run RUN --cache CACHE --evaluator FGD   # another stage-2 run

Time: 60 s of synthetic speech -> a BEAT2 npz (``Generator.generate``, warm: the features of the 60 s
are computed once first, and a 3-s call per setting compiles its window program) at the paper-size
config with random weights (``bench_models``: the weights' values do not change the time), one sample,
HuBERT-base features included.

Quality: ``magjax evaluate --controls`` of ``--demo``'s trained tiny stage-2 run (``magjax demo``
builds it; this script runs the demo when the folder has none) on the demo corpus's held-out test split,
``--samples`` samples per sequence: FGD (the demo's tiny evaluator), BC and Diversity of the generated
rows and of the shuffled-audio control (the same model on another sequence's audio and words).
"""

from __future__ import annotations

import tempfile

from magjax.generation.sampling import SamplerConfig
from scripts.bench.fixtures import add_run_args, resolve_run
from scripts.bench.timing import topic_parser, warm_generate_s, write_json

SETTINGS = {
    "DDPM 50 steps, 16 rounds (MAR's)": SamplerConfig(),
    "DDIM 25 steps, 16 rounds": SamplerConfig(method="ddim", diffusion_steps="25"),
    "DDIM 10 steps, 16 rounds": SamplerConfig(method="ddim", diffusion_steps="10"),
    "DDPM 50 steps, 8 rounds": SamplerConfig(num_iter=8),
    "DDPM 10 steps, 6 rounds (--preset live)": SamplerConfig(num_iter=6, diffusion_steps="10"),
    "DDIM 25 steps, 8 rounds": SamplerConfig(num_iter=8, method="ddim", diffusion_steps="25"),
    "DDIM 10 steps, 8 rounds": SamplerConfig(num_iter=8, method="ddim", diffusion_steps="10"),
}
QUICK = ("DDPM 10 steps, 6 rounds (--preset live)", "DDIM 10 steps, 8 rounds")  # --quick: a DDPM and a DDIM setting, the cheapest


def time_settings(settings: dict, size: str = "paper", seconds: float = 60.0) -> dict[str, float]:
    """Warm wall seconds of ``Generator.generate`` on ``seconds`` of speech per setting at ``size``."""
    from scripts.bench.fixtures import bench_generator, speech_wav

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        _, _, gen, label = bench_generator(size, tmp)
        audio = speech_wav(tmp, seconds)
        gen.features(audio, int(seconds * 30))  # compiles the feature extractors' shapes for this length
        for name, scfg in settings.items():
            out[name] = round(warm_generate_s(gen, audio, scfg), 2)
            print(f"  {out[name]:7.2f} s  {name}  ({label})", flush=True)
    return out


def quality(settings: dict, run: str, cache: str, evaluator: str, samples: int) -> dict[str, dict]:
    """FGD, BC, Diversity of a stage-2 run and its shuffled-audio control on the cache's test split, per setting."""
    from magjax.eval.evaluate import SHUFFLED_ROW, evaluate

    out = {}
    for name, scfg in settings.items():
        report = evaluate(run, cache, evaluator=evaluator, sampler=scfg, samples=samples, controls=True)
        rows = {r["name"]: r for r in report["rows"]}
        keys = ("fgd", "bc", "diversity", "wrist_loudness_r")
        out[name] = {"model": {k: rows["MAG (this checkpoint)"][k] for k in keys},
                     "shuffled_audio": {k: rows[SHUFFLED_ROW["phrases"]][k] for k in keys},
                     "ground_truth": {k: rows["ground truth"][k] for k in keys}}
        m, sh = out[name]["model"], out[name]["shuffled_audio"]
        print(f"  FGD x10 {10 * m['fgd']:.3f} BC x10 {10 * m['bc']:.3f} Div {m['diversity']:.3f} r {m['wrist_loudness_r']:+.3f} | "
              f"shuffled FGD x10 {10 * sh['fgd']:.3f} BC x10 {10 * sh['bc']:.3f} r {sh['wrist_loudness_r']:+.3f} | {name}", flush=True)
    return out


def main(argv=None) -> int:
    p = topic_parser("sampler_settings", __doc__)
    add_run_args(p)
    p.add_argument("--samples", type=int, default=3, help="samples per test sequence for the quality columns")
    p.add_argument("--skip-time", action="store_true", help="only the quality columns")
    p.add_argument("--skip-quality", action="store_true", help="only the time column")
    p.add_argument("--json", help="write the results here too")
    p.add_argument("--quick", action="store_true", help="CI smoke run: two cheap settings (DDPM and DDIM), one sample, "
                   "the tiny size's time for 5 s")
    args = p.parse_args(argv)
    settings = {k: SETTINGS[k] for k in QUICK} if args.quick else SETTINGS
    samples = 1 if args.quick else args.samples
    res: dict = {}
    if not args.skip_quality:
        run, cache, evaluator = resolve_run(p, args, "quality needs --demo DIR, or --run, --cache and --evaluator (or --skip-quality)")
        print("quality (tiny model, held-out synthetic test split):")
        res["quality"] = quality(settings, run, cache, evaluator, samples)
    if not args.skip_time:
        size, seconds = ("tiny", 5.0) if args.quick else ("paper", 60.0)
        print(f"time for {seconds:g} s of speech ({size} size, warm):")
        res["time"] = {"size": size, "seconds": seconds, "wall_s": time_settings(settings, size, seconds)}
    write_json(args.json, res)
    return 0
