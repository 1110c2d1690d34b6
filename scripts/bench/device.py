"""One command that measures magjax on whatever accelerator it runs on, and writes the BENCHMARKS.md table.

    python -m scripts.bench device [--tiny] [--out device_check.md] [--json rows.json] [--skip-parity] [--dtypes float32,bfloat16]

What it does (at the paper-size configs with random weights; ``--tiny``: the tiny configs, what CI runs on
a CPU to keep the script working):
  1. the device, its count and the versions of jax, jaxlib, flax, optax;
  2. both training steps (MTA-VAE at batch 64, MMAG at batch 120: the configs' batches; tiny: 16) in float32
     and bfloat16 (``train.compute_dtype``), each the jitted step ``magjax train`` runs: windows/s, ms/step,
     TFLOP/s from XLA's cost analysis and, on an accelerator in ``magjax.train.accelerators``, MFU;
  3. the sampler (default settings): one window, and 60 s of speech end to end (tiny: 5 s), warm, and the kernels
     one window launches (``kernel_launches``: at the default phases and at one phase);
  4. ``magjax parity`` with ``JAX_DEFAULT_MATMUL_PRECISION=highest`` (the JAX side on this device, the torch
     twin on the CPU): every module's max error against its tolerance.
The phases run in that order of value (train steps float32, bfloat16, the sampler, parity); each writes its
rows to ``--out`` (and ``--json``) as soon as it ends, so a run cut short keeps what it measured, and
``--budget SECONDS`` (default 480: 8 minutes, compiles included) skips a phase whose estimate
(``ESTIMATE_S``) would not fit in what is left; a skipped phase is named in the table.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time

from scripts.bench.timing import commit, topic_parser

#: a phase's expected seconds (compiles included): paper size on one GPU, tiny on a 2-core CPU
ESTIMATE_S = {"paper": {"train float32": 90, "train bfloat16": 90, "sampler": 150, "parity": 120},
              "tiny": {"train float32": 25, "train bfloat16": 25, "sampler": 30, "parity": 90}}


def header() -> dict:
    import flax
    import jax
    import jaxlib
    import optax

    d = jax.devices()[0]
    return {"device": d.device_kind, "platform": d.platform, "devices": jax.device_count(), "jax": jax.__version__,
            "jaxlib": jaxlib.__version__, "flax": flax.__version__, "optax": optax.__version__, "python": platform.python_version(),
            "host": f"{platform.machine()}, {os.cpu_count()} cores", "commit": commit()}



@functools.lru_cache(maxsize=1)
def _models(size: str):
    """Both stages at ``size`` with random weights, built once for the train-step phases."""
    from scripts.bench import models as bench_models

    vtask, vparams, voptim = bench_models.stage1(size)
    mtask, mparams, moptim = bench_models.stage2(size, vtask, vparams)
    return vtask, vparams, voptim, mtask, mparams, moptim


def train_steps(size: str, repeats: int, dtypes=("float32", "bfloat16")) -> list[dict]:
    """Both stages' train steps in float32 and bfloat16: the loop's jitted step on one device."""
    import jax
    import jax.numpy as jnp

    from magjax.train.configs import TrainConfig
    from magjax.train.loop import jit_step, step_performance
    from magjax.train.optim import make_optimizer
    from magjax.train.sharding import make_mesh, state_shardings
    from magjax.train.state import TrainState
    from scripts.bench import models as bench_models

    mesh = make_mesh(1)
    vtask, vparams, voptim, mtask, mparams, moptim = _models(size)
    batches = {"MTA-VAE": 16 if size == "tiny" else 64, "MMAG": 16 if size == "tiny" else 120}
    rows = []
    for name, task, params, optim, make_batch, frozen in (
            ("MTA-VAE", vtask, vparams, voptim, bench_models.vae_batch, None),
            ("MMAG", mtask, mparams, moptim, bench_models.mmag_batch, mtask.frozen)):
        b = batches[name]
        batch = make_batch(task, b)
        tx = make_optimizer(optim)
        for dtype in dtypes:
            t = task if dtype == "float32" else task.with_compute_dtype(jnp.bfloat16)
            tcfg = TrainConfig(batch_size=b, compute_dtype=dtype)
            state = jax.jit(lambda p: TrainState.create(p, tx))(params)
            sh = state_shardings(mesh, jax.eval_shape(lambda s: s, state))
            key = jax.random.key(0)
            t0 = time.perf_counter()
            step = jit_step(t, tx, optim.ema_decay, tcfg, mesh, sh).lower(state, frozen, batch, key).compile()
            compile_s = time.perf_counter() - t0
            perf = step_performance(step, mesh, dtype)
            state, m = step(state, frozen, batch, key)
            jax.block_until_ready(m)
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                state, m = step(state, frozen, batch, key)
                jax.block_until_ready(m)
                times.append(time.perf_counter() - t0)
            step_s = sorted(times)[len(times) // 2]
            row = perf.row(step_s)
            rows.append({"what": f"{name} train step, {dtype}", "size": f"{size}, batch {b} x 64 frames",
                         "windows_per_s": round(b / step_s, 1), "ms_per_step": round(1e3 * step_s, 2),
                         "tflops_per_s": row["tflops_per_s"], "mfu": row.get("mfu"), "compile_s": round(compile_s, 1),
                         "loss": round(float(m["loss"]), 4)})
            print(rows[-1], flush=True)
            del state
    return rows


NOT_KERNELS = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while", "call", "conditional",
               "after-all", "partition-id", "replica-id"}


def kernel_launches(hlo: str) -> int:
    """Kernels one run of a compiled program launches, from its optimised HLO text (``compiled.as_text()``):
    every instruction that runs as a kernel (a fusion, a custom call such as a GEMM, a copy, an unfused op; not
    parameters, tuples, constants or control flow) counted once per execution, a ``while`` body as many times
    as its known trip count (XLA's ``known_trip_count``), a ``call`` as its callee, a ``conditional`` as its
    costliest branch. On a GPU each is a launch; on the CPU, a thunk."""
    comps, entry, name = {}, None, None
    for line in hlo.splitlines():
        head = re.match(r"^(ENTRY )?%([\w.\-]+) ", line)
        if head:
            name = head.group(2)
            comps[name] = []
            entry = name if head.group(1) else entry
        elif name and line.startswith("  ") and " = " in line:
            comps[name].append(line)

    @functools.cache
    def count(comp: str) -> int:
        total = 0
        for ins in comps.get(comp, []):
            op = re.search(r" = [^ ]+(?: [^ ]+)*? ([a-z][\w\-]*)\(", ins.split(", metadata=")[0])
            op = op.group(1) if op else ""
            if op == "while":
                trips = re.search(r'"known_trip_count":\{"n":"(\d+)"', ins)
                body, cond = re.search(r"body=%([\w.\-]+)", ins).group(1), re.search(r"condition=%([\w.\-]+)", ins).group(1)
                total += (int(trips.group(1)) if trips else 1) * (count(body) + count(cond))
            elif op == "call":
                total += count(re.search(r"to_apply=%([\w.\-]+)", ins).group(1))
            elif op == "conditional":
                branches = re.findall(r"%([\w.\-]+)", ins.split("branch_computations=")[-1].split("}")[0])
                total += max((count(b) for b in branches), default=0)
            elif op and op not in NOT_KERNELS:
                total += 1
        return total

    return count(entry) if entry else 0


def sampler(size: str) -> list[dict]:
    """The default sampler on one window and on a recording, warm (second call); with the window's kernel
    launches (``kernel_launches``), at the default phases and at one phase (``--phases 1``)."""
    import dataclasses

    import jax
    import numpy as np

    from magjax.core.conventions import FPS
    from magjax.generation.sampling import SamplerConfig, make_window_sampler, sampler_phases
    from scripts.bench.fixtures import bench_generator, speech_wav

    seconds = 5 if size == "tiny" else 60
    scfg = SamplerConfig()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        model, params, gen, label = bench_generator(size, tmp)
        audio = speech_wav(tmp, seconds)
        l, c, n_seed = model.cfg.length, model.cfg.token_dim, model.seed_frames
        one = audio[: 16000 * l * model.codec.stride // FPS]  # one window of speech
        low, hub, words = model.audio_text({k: v[:l][None] for k, v in gen.features(one, l).items()})
        args = (params, low, hub, words, np.zeros(1, np.int32), np.zeros((1, l, c), np.float32), jax.random.key(0)[None])
        count = lambda s: kernel_launches(make_window_sampler(model, s, n_seed).lower(*args).compile().as_text())
        launches = {"kernels_per_window": count(scfg)}
        one_phase = dataclasses.replace(scfg, phases=1)
        same = sampler_phases(model, scfg, l, n_seed) == sampler_phases(model, one_phase, l, n_seed)  # one program (tiny)
        launches["kernels_per_window_one_phase"] = launches["kernels_per_window"] if same else count(one_phase)
        for what, wav in (("one window", one), (f"{seconds} s of speech", audio)):
            gen.generate(wav, speaker=0, sampler=scfg)
            t0 = time.perf_counter()
            motion = gen.generate(wav, speaker=0, sampler=scfg)
            wall = time.perf_counter() - t0
            rows.append({"what": f"sampler, {what} -> BEAT2 npz (warm)", "size": f"{label}, {scfg.num_iter} rounds x "
                         f"{scfg.diffusion_steps} DDPM steps", "seconds": round(wall, 3), "frames": int(motion.num_frames),
                         "realtime_factor": round(len(wav) / 16000 / wall, 2), **(launches if what == "one window" else {})})
            print(rows[-1], flush=True)
    return rows


def parity(tiny: bool) -> list[dict]:
    """``magjax parity`` in a child process with the highest matmul precision on this device."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "parity.json")
        cmd = [sys.executable, "-m", "magjax", "parity", "--json", out] + (["--modules", "diffloss,mmag"] if tiny else [])
        env = dict(os.environ, JAX_DEFAULT_MATMUL_PRECISION="highest")
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if not os.path.exists(out):
            return [{"what": "magjax parity", "ok": False, "error": (proc.stderr or proc.stdout).strip().splitlines()[-1:]}]
        with open(out) as fh:
            results = json.load(fh)
    return [{"what": f"parity: {r['module']}", "max_abs": r["max_abs"], "tol": r["tol"], "ok": r["ok"]} for r in results]


def markdown(head: dict, rows: list[dict]) -> str:
    lines = [f"Device check (`python -m scripts.bench device`), commit `{head['commit']}`: {head['devices']} x {head['device']} "
             f"({head['platform']}), jax {head['jax']}, jaxlib {head['jaxlib']}, flax {head['flax']}, host {head['host']}.", "",
             "| step | windows/s | ms/step | TFLOP/s | MFU | compile s |", "|---|---|---|---|---|---|"]
    for r in rows:
        if "windows_per_s" in r:
            mfu = "-" if r["mfu"] is None else f"{100 * r['mfu']:.1f}%"
            lines.append(f"| {r['what']} ({r['size']}) | {r['windows_per_s']} | {r['ms_per_step']} | {r['tflops_per_s']} | {mfu} | "
                         f"{r['compile_s']} |")
    lines += ["", "| sampler | s (warm) | real-time factor | kernels per window (one phase) |", "|---|---|---|---|"]
    lines += [f"| {r['what']} ({r['size']}) | {r['seconds']} | {r['realtime_factor']}x | "
              + (f"{r['kernels_per_window']} ({r['kernels_per_window_one_phase']})" if "kernels_per_window" in r else "-") + " |"
              for r in rows if "seconds" in r]
    par = [r for r in rows if r["what"].startswith("parity") or r["what"] == "magjax parity"]
    if par:
        lines += ["", "| parity (highest precision) | max abs | tolerance | ok |", "|---|---|---|---|"]
        lines += [f"| {r['what'][8:] if r['what'].startswith('parity: ') else r['what']} | {r.get('max_abs', '-'):.3g} | "
                  f"{r.get('tol', '-')} | {'yes' if r['ok'] else 'NO'} |" if "max_abs" in r else
                  f"| {r['what']} | - | - | NO ({r.get('error')}) |" for r in par]
    skipped = [r for r in rows if "skipped" in r]
    if skipped:
        lines += [""] + [f"Skipped: {r['what'][6:]} ({r['skipped']})." for r in skipped]
    return "\n".join(lines) + "\n"


def write(head: dict, rows: list[dict], out: str, json_path: str | None) -> str:
    text = markdown(head, rows)
    with open(out + ".part", "w") as fh:
        fh.write(text)
    os.replace(out + ".part", out)
    if json_path:
        with open(json_path + ".part", "w") as fh:
            json.dump({"meta": head, "rows": rows}, fh, indent=1)
        os.replace(json_path + ".part", json_path)
    return text


def main(argv=None) -> int:
    parser = topic_parser("device", __doc__)
    parser.add_argument("--tiny", action="store_true", help="the tiny configs (CI on a CPU)")
    parser.add_argument("--out", default="device_check.md", help="markdown table to write (default device_check.md)")
    parser.add_argument("--json", help="also write the rows as JSON here")
    parser.add_argument("--skip-parity", action="store_true", help="leave out magjax parity")
    parser.add_argument("--dtypes", default="float32,bfloat16", help="compute dtypes of the train steps (default both)")
    parser.add_argument("--budget", type=float, default=480.0, help="seconds for the whole run (default 480); a phase "
                        "whose estimate does not fit in what is left is skipped")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    size = "tiny" if args.tiny else "paper"
    head = header()
    head["budget_s"] = args.budget
    print(json.dumps(head), flush=True)
    repeats = 3 if args.tiny else 10
    phases = [(f"train {d}", functools.partial(train_steps, size, repeats, (d,))) for d in args.dtypes.split(",")]
    phases.append(("sampler", functools.partial(sampler, size)))
    if not args.skip_parity:
        phases.append(("parity", functools.partial(parity, args.tiny)))
    rows: list[dict] = []
    write(head, rows, args.out, args.json)
    for name, run in phases:
        left = max(0.0, args.budget - (time.perf_counter() - t0))
        need = ESTIMATE_S[size].get(name, 60)
        if need > left:
            rows.append({"what": f"phase {name}", "skipped": f"budget: {left:.0f} s left, about {need} s needed"})
            print(rows[-1], flush=True)
        else:
            rows += run()
        head["elapsed_s"] = round(time.perf_counter() - t0, 1)
        text = write(head, rows, args.out, args.json)
    print(text)
    return 0 if all(r.get("ok", True) for r in rows) else 1
