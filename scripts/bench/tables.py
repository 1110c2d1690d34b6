"""The paper's experiments as one runnable script: the rows of Table 1 (MAG with a VAE / with the MTA-VAE),
Table 3 (stage 1: VQ-VAE, VAE, MT-, MA-, MTA-VAE) and Table 4 (MAG without HGAT, without text), trained
and evaluated with magjax's own commands, written as one table.

    python -m scripts.bench tables --out runs/tables                       # tiny, synthetic corpus, CPU
    python -m scripts.bench tables --out runs/tables_beat2 --corpus BEAT2_ROOT --scale paper \\
        --clap-model CLAP_DIR --hubert-model HUBERT_DIR --word-vectors crawl-300d-2M.vec \\
        --evaluator AESKConv_240_100.bin                                       # paper scale, accelerator
    python -m scripts.bench tables --out runs/tables_face --face           # every row with the face as a fourth part

Every step is the command a user would run (``magjax prepare``, ``train evaluator|vae|mmag``,
``evaluate``), in OUT/<step>; re-running skips finished steps, so an interrupted run continues. Without
``--corpus`` a synthetic corpus is made in OUT/corpus, and without ``--clap-model`` the MT/MA/MTA rows
align to a random-weight tiny CLAP: those numbers show the pipeline, not whether alignment helps (the
table says so). Without ``--evaluator`` magjax trains its own (EMAGE's architecture): its FGD is not
comparable with published FGD.
"""

from __future__ import annotations

import json
import os

from scripts.bench.timing import topic_parser

TABLE3 = ("vqvae", "vae", "mt_vae", "ma_vae", "mta_vae")
TABLE3_NAMES = {"vqvae": "VQ-VAE", "vae": "VAE", "mt_vae": "MT-VAE", "ma_vae": "MA-VAE", "mta_vae": "MTA-VAE"}
# (row name, stage-1 row it sits on, mag_beat2 variant)
TABLE1 = (("MAG (VAE)", "vae", "mag"), ("MAG (MTA-VAE)", "mta_vae", "mag"))
TABLE4 = (("MAG w/o HGAT", "mta_vae", "no_hgat"), ("MAG w/o text", "mta_vae", "no_text"), ("MAG (full)", "mta_vae", "mag"))


def _run(argv: list[str]) -> None:
    from magjax.cli import main

    print("$ magjax " + " ".join(argv), flush=True)
    if main(argv) != 0:
        raise SystemExit(f"step failed: magjax {' '.join(argv)}")


def main(argv=None) -> int:
    p = topic_parser("tables", __doc__)
    p.add_argument("--out", required=True, help="working folder (one subfolder per step; re-runs skip finished steps)")
    p.add_argument("--corpus", help="BEAT2-format root (default: a synthetic corpus made in OUT/corpus)")
    p.add_argument("--scale", choices=("tiny", "paper"), default="tiny", help="tiny CPU configs or the paper's sizes")
    p.add_argument("--tables", default="1,3,4", help="which tables, comma separated (1, 3, 4)")
    p.add_argument("--clap-model", help="CLAP model directory for the alignment targets (default: random tiny CLAP)")
    p.add_argument("--hubert-model", help="HuBERT directory (paper scale: the HGAT's high-level audio)")
    p.add_argument("--word-vectors", help="fastText .bin/.vec for the text branch")
    p.add_argument("--evaluator", help="FGD evaluator: EMAGE's AESKConv_240_100.bin or a workdir (default: train one)")
    p.add_argument("--vae-steps", type=int, help="override stage-1 steps")
    p.add_argument("--mmag-steps", type=int, help="override stage-2 steps")
    p.add_argument("--evaluator-steps", type=int, help="override evaluator steps")
    p.add_argument("--samples", type=int, default=1, help="samples per test sequence")
    p.add_argument("--protocol", choices=("emage", "full"), default="emage",
                   help="stage-2 evaluation protocol (magjax evaluate --protocol): emage, the published tables' (default), or full")
    p.add_argument("--setting", choices=("beat2", "beat2-new"), default="beat2",
                   help="metric recipe (magjax evaluate --setting): beat2, EMAGE's original code (default), or beat2-new")
    p.add_argument("--quick", action="store_true", help="a smoke run at `magjax demo --quick`'s sizes: its corpus, steps and sampler")
    p.add_argument("--face", action="store_true", help="every row with the face as a fourth part (the cache with "
                   "--features face, the configs' face variants): the tables gain the face's columns")
    p.add_argument("--devices", type=int, help="devices to train on (default: all; the test suite's 8 fake CPU devices "
                   "share 2 cores, so it passes 1)")
    args = p.parse_args(argv)
    from magjax.commands.demo import QUICK_CORPUS, QUICK_SAMPLER, QUICK_STEPS

    tables = {int(t) for t in args.tables.split(",") if t}
    if not tables <= {1, 3, 4}:
        raise SystemExit(f"--tables takes 1, 3 and 4, got {args.tables}")
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    tiny = (",tiny" if args.scale == "tiny" else "") + (",face" if args.face else "")

    corpus = args.corpus
    if corpus is None:
        corpus = os.path.join(out, "corpus")
        if not os.path.exists(os.path.join(corpus, "train_test_split.csv")):
            q = QUICK_CORPUS
            extra = ["--speakers", str(q.speakers), "--minutes", str(q.minutes),
                     f"--config.clip_seconds={q.clip_seconds}"] if args.quick else []
            _run(["make-data", "synthetic", "--out", corpus, *extra])
    clap = args.clap_model
    if clap is None:
        from magjax.testing.random_models import make_random_clap

        clap = os.path.join(out, "random_clap")
        if not os.path.exists(clap):
            make_random_clap(clap, ["a synthetic corpus of speech and gestures"] * 20)
    cache = os.path.join(out, "cache")
    if not os.path.exists(os.path.join(cache, "manifest.json")):
        prep = ["prepare", "--data", corpus, "--out", cache, "--features", "clap", "--clap-model", clap, "--no-progress"]
        prep += ["--features", "face"] if args.face else []
        if args.quick:
            prep += ["--config", "configs/prepare.py:tiny"]
        if args.hubert_model:
            prep += ["--features", "hubert", "--hubert-model", args.hubert_model]
        if args.word_vectors:
            prep += ["--word-vectors", args.word_vectors]
        _run(prep)

    def steps(value):
        return [f"--config.train.steps={value}", f"--config.optim.total_steps={value}"] if value else []

    common = ["--no-progress"] + (["--config.train.eval_every=0"] if args.quick else [])
    common += ["--devices", str(args.devices)] if args.devices else []
    vae_steps = args.vae_steps or (QUICK_STEPS["vae"] if args.quick else None)
    mmag_steps = args.mmag_steps or (QUICK_STEPS["mmag"] if args.quick else None)
    ev_steps = args.evaluator_steps or (QUICK_STEPS["evaluator"] if args.quick else None)
    evaluator = args.evaluator
    if evaluator is None:
        evaluator = os.path.join(out, "evaluator")
        if not _finished(evaluator):
            _run(["train", "evaluator", "--config", f"configs/fgd_evaluator.py:{'tiny' if args.scale == 'tiny' else 'full'}", "--data",
                  cache,
                  "--workdir", evaluator, *steps(ev_steps), *common])

    need_vae = set(TABLE3) if 3 in tables else set()
    need_vae |= {r[1] for r in TABLE1} if 1 in tables else set()
    need_vae |= {r[1] for r in TABLE4} if 4 in tables else set()
    for row in [r for r in TABLE3 if r in need_vae]:
        work = os.path.join(out, f"vae_{row}")
        if not _finished(work):
            _run(["train", "vae", "--config", f"configs/mtavae_beat2.py:{row}{tiny}", "--data", cache, "--workdir", work,
                  *steps(vae_steps), *common])
    mmag_rows = ([r for r in TABLE1] if 1 in tables else []) + ([r for r in TABLE4 if r[2] != "mag"] if 4 in tables else [])
    use_hubert = [] if args.hubert_model else ["--config.use_hubert=False"]
    for _, vae_row, variant in mmag_rows:
        work = os.path.join(out, f"mmag_{variant}_on_{vae_row}")
        if not _finished(work):
            _run(["train", "mmag", "--config", f"configs/mag_beat2.py:{variant}{tiny}", "--data", cache,
                  "--vae", os.path.join(out, f"vae_{vae_row}"), "--workdir", work, *steps(mmag_steps), *use_hubert, *common])

    reports = {}
    evaluations = [(f"vae_{r}", os.path.join(out, f"vae_{r}")) for r in TABLE3 if 3 in tables]
    evaluations += [(f"mmag_{v}_on_{b}", os.path.join(out, f"mmag_{v}_on_{b}")) for _, b,
                    v in mmag_rows + (list(TABLE4[2:]) if 4 in tables else [])]
    for name, work in dict(evaluations).items():
        target = os.path.join(work, "evaluation", "evaluation.json")
        if not os.path.exists(target):
            ev = ["evaluate", "--checkpoint", work, "--data", cache, "--evaluator", evaluator, "--samples", str(args.samples),
                  "--protocol", args.protocol, "--setting", args.setting, "--no-progress"]
            if args.quick:
                ev += ["--num-iter", str(QUICK_SAMPLER.num_iter), "--steps", QUICK_SAMPLER.diffusion_steps]
            _run(ev)
        with open(target) as fh:
            reports[name] = json.load(fh)
    text = format_tables(reports, tables, synthetic=args.corpus is None, random_clap=args.clap_model is None,
                         own_evaluator=args.evaluator is None, scale=args.scale)
    with open(os.path.join(out, "tables.md"), "w") as fh:
        fh.write(text + "\n")
    with open(os.path.join(out, "tables.json"), "w") as fh:
        json.dump({k: {"rows": v["rows"], "reconstruction": v.get("reconstruction"), "evaluator": v["evaluator"]}
                   for k, v in reports.items()}, fh, indent=1)
    print(text)
    print(f"written: {os.path.join(out, 'tables.md')}, tables.json")
    return 0


def _finished(workdir: str) -> bool:
    """A run whose last checkpoint reached its configured steps (the checkpoint meta records both)."""
    from magjax.core.checkpoint import find_checkpoints

    if not os.path.isdir(os.path.join(workdir, "checkpoints")):
        return False
    try:
        ck = find_checkpoints(workdir)
        meta = ck.read_meta()
        ck.close()
    except Exception:
        return False
    conf = meta.get("config", {})
    conf = conf.get("config", conf)
    return int(meta.get("step", -1)) >= int(conf.get("train", {}).get("steps", 1 << 30))


def _recipe_line(reports: dict) -> str:
    """Which metric recipe and protocols the reports used (read from the reports themselves)."""
    if not reports:
        return ""
    settings = sorted({r["setting"]["name"] for r in reports.values()})
    protocols = sorted({r.get("protocol", "full") for r in reports.values() if r["kind"] == "mmag"})
    return (f"Metric recipe: {', '.join(settings)}. Stage-2 protocol: {', '.join(protocols) or 'none evaluated'} "
            "(emage: EMAGE's test loop, 60 * rounds + 4 frames per sequence; full: every frame). Stage 1 scores every frame.")


def format_tables(reports: dict, tables: set, *, synthetic: bool, random_clap: bool, own_evaluator: bool, scale: str) -> str:
    method = lambda rep: rep["rows"][0]
    stage2 = next((r for r in reports.values() if r["kind"] == "mmag"), None)
    gt = (stage2 or next(iter(reports.values())))["rows"][-1] if reports else None
    face = any("face_coef_mse" in rep["rows"][0] for rep in reports.values())
    lines = [f"Scale: {scale}. Data: {'the synthetic corpus (not BEAT2)' if synthetic else 'the given corpus'}. "
             f"FGD evaluator: {'magjax-trained (EMAGE architecture; not comparable with published FGD)' if own_evaluator else 'as given'}.",
             "Published-table scale: FGD x10, BC "
             "x10." + (" Alignment targets: a random-weight tiny CLAP (pipeline check only)." if random_clap else ""),
             _recipe_line(reports)]
    if face:
        lines.append("Face (a fourth part): MSE and LVD over the jaw's axis-angle and the 100 expression coefficients; lip-sync r: "
                     "the jaw's opening against the audio's loudness (ground truth's own in its row).")
    lines.append("")
    extra = " face MSE | LVD | lip-sync r |" if face else ""
    rule = "---|---|---|" if face else ""

    def row(name, r, rec=""):
        cells = f"| {name} | {max(r['fgd'], 0) * 10:.3f} | {r['bc'] * 10:.3f} | {r['diversity']:.3f} |{rec}"
        if face:
            has = "face_coef_mse" in r
            cells += f" {r['face_coef_mse']:.4f} | {r['face_coef_lvd']:.4f} | {r['lip_sync_r']:+.3f} |" if has else " | | |"
        return cells

    if 1 in tables:
        lines += ["Table 1 (BEAT2 layout): method | FGD | BC | Diversity", "| method | FGD x10 | BC x10 | Diversity |" + extra,
                  "|---|---|---|---|" + rule]
        for name, b, v in TABLE1:
            if f"mmag_{v}_on_{b}" in reports:
                lines.append(row(name, method(reports[f"mmag_{v}_on_{b}"])))
        if gt:
            lines.append(row("ground truth", gt))
        lines.append("")
    if 3 in tables:
        lines += ["Table 3 (stage 1): Rec | FGD | BC | Diversity of the reconstructions",
                  "| stage 1 | FGD x10 | BC x10 | Diversity | Rec (rot6d MSE) | angle/joint (deg) "
                  "|" + extra, "|---|---|---|---|---|---|" + rule]
        for r in TABLE3:
            rep = reports.get(f"vae_{r}")
            if rep:
                rec = rep["reconstruction"]
                lines.append(row(TABLE3_NAMES[r], method(rep), f" {rec['rec_mse']:.5f} | {rec['angle_deg']:.3f} |"))
        lines.append("")
    if 4 in tables:
        lines += ["Table 4 (ablations on the MTA-VAE)", "| variant | FGD x10 | BC x10 | Diversity |" + extra, "|---|---|---|---|" + rule]
        for name, b, v in TABLE4:
            if f"mmag_{v}_on_{b}" in reports:
                lines.append(row(name, method(reports[f"mmag_{v}_on_{b}"])))
    return "\n".join(lines)
