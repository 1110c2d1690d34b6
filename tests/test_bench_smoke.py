"""CI runs each benchmark at tiny size so the scripts never rot: no timing is asserted, but every row carries
the columns BENCHMARKS.md quotes, with finite values and ratios in a sane range (``check_rows``). The scripts
run in this process (``run_script``), one after another on one worker (conftest's ``smoke`` group; those on
the trained tiny run, with the ``stage2`` group)."""

import json
import pathlib

import pytest
from scripts_in_process import check_rows, run_script

pytestmark = pytest.mark.slow  # each runs a script end to end at smoke size (compiles dominate)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_reproduce_tables_quick(tmp_path):
    """Table 1 end to end at smoke size (--quick: the demo's tiny corpus and steps); the table has every row."""
    pytest.importorskip("transformers")  # the random CLAP behind the MTA-VAE row
    script = ["--out", tmp_path / "t", "--quick", "--tables", "1", "--devices", "1"]
    res = run_script("bench", ["tables", *script])
    assert res.returncode == 0, res.stderr[-3000:]
    text = (tmp_path / "t" / "tables.md").read_text()
    assert "| MAG (VAE) |" in text and "| MAG (MTA-VAE) |" in text and "| ground truth |" in text
    assert "synthetic corpus (not BEAT2)" in text and "random-weight tiny CLAP" in text
    assert "Metric recipe: beat2. Stage-2 protocol: emage" in text
    data = json.loads((tmp_path / "t" / "tables.json").read_text())
    assert set(data) == {"mmag_mag_on_vae", "mmag_mag_on_mta_vae"}
    for table in data.values():
        for row in table["rows"]:
            assert row["fgd"] > -1e-5 and 0 < row["bc"] < 2 and row["diversity"] > 0, row  # ground truth: 0 up to sqrtm rounding
    # re-running skips every finished step
    res = run_script("bench", ["tables", *script])
    assert res.returncode == 0 and "$ magjax train" not in res.stdout


def _bench(tmp_path, *args):
    out = tmp_path / "bench.json"
    res = run_script("bench", [*args, "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    check_rows(rows)
    return rows


def test_bench_sections_quick(tmp_path):
    """Every section in one process, but table3 (its rows train in tests/test_vae_variants.py) and scaling (below)."""
    pytest.importorskip("torch")
    pytest.importorskip("transformers")
    sections = ("data", "features", "sampling", "batch", "train", "train_scaling", "parallel", "fsdp")
    rows = _bench(tmp_path, *sections)
    by = {s: {r["benchmark"]: r for r in rows if r["section"] == s} for s in sections}
    assert {"synthetic corpus generation", "forward kinematics (jit, 55 joints)"} <= set(by["data"])
    assert all(r["value"] > 0 for r in by["data"].values())
    assert {"input: batch gather (WindowSource.read), host", "input: loader, 2 worker processes, on the device"} <= set(by["data"])
    mem = {k: r for k, r in by["fsdp"].items() if "memory" in k}
    repl, fsdp = mem["MMAG train step per-device memory, state replicated"], mem["MMAG train step per-device memory, state fsdp"]
    assert fsdp["arguments_mb"] < repl["arguments_mb"]  # each device holds a slice of the state
    assert by["fsdp"]["MMAG train step, FSDP state, run"]["finite"]
    assert {"MFCC (40)", "HuBERT tiny (random weights, torch CPU)",
            "HuBERT tiny (random weights, magjax Flax, jit CPU)"} <= set(by["features"])
    sampling = by["sampling"]
    warm = sampling["5 s of speech -> BEAT2 npz (Generator.generate), warm"]
    assert warm["value"] > 0 and warm["rtf"] > 0
    assert sum(r["share"] for k, r in sampling.items() if k.startswith("split: ")) > 0.3  # the parts add up to a good share
    torch_row = sampling["one window (torch reference sampler, eager, visible-only encoder as MAR's, same draws)"]
    assert torch_row["repeats"] == 3 and torch_row["jax_speedup"] > 0 and torch_row["jax_one_phase_speedup"] > 0
    assert torch_row["key_masked_encoder_s"] > 0
    window = sampling["one window (jitted sampler, warm)"]
    assert window["phases"] >= 1 and 0 < window["gflop"] <= window["one_phase_gflop"] and window["one_phase_s"] > 0
    (floor,) = [r for name, r in sampling.items() if name.startswith("denoiser step vs its floor")]
    assert floor["floor_ms"] == pytest.approx(max(floor["bytes_floor_ms_per_step"], floor["compute_floor_ms_per_step"]), abs=2e-3)
    assert floor["x_path_from"] == "cache" and floor["once_mb"] > 0 and floor["gflop_per_step"] > 0  # the tiny head fits any cache
    for name in ("MTA-VAE", "MMAG"):
        ours = by["train"][f"{name} train step, magjax (jit)"]
        assert ours["value"] > 0 and ours["gflop_per_step"] > 0 and ours["of_ceiling"] > 0
        assert by["train"][f"{name} train step, torch reference (eager)"]["jax_speedup"] > 0
    assert {"MTA-VAE train step (magjax jit)", "MMAG train step (magjax jit)"} <= set(by["train_scaling"])
    batch = [r for r in rows if r["section"] == "batch"]
    assert [r["size"].rsplit(", ", 1)[1] for r in batch if r["benchmark"] == "window sampler, one call"] == ["batch 1", "batch 2"]
    assert all(r["gflop"] > 0 and r["of_ceiling"] > 0 for r in batch if r["benchmark"] == "window sampler, one call")
    files = next(r for r in batch if r["benchmark"].startswith("2 files"))
    assert files["value"] > 0 and files["vs_one_file"] > 0
    diff = by["parallel"]["8-device vs 1-device step: max |params diff| after 3 steps"]
    assert diff["value"] < 1e-4 and diff["loss_max_rel_diff"] < 1e-5  # the sharded step computes the same numbers


def test_sampler_settings_and_stream_quick(stage2, stage2_evaluator, tmp_path):
    """scripts/bench/sampler_settings.py --quick: two settings' quality (the trained tiny run, with its
    shuffled-audio control) and time (tiny size); scripts/bench/stream.py, bench live_hubert and bench hints --quick on the same
    run."""
    out = tmp_path / "settings.json"
    res = run_script("bench", ["sampler_settings", "--run", stage2 / "mmag", "--cache", stage2 / "cache", "--evaluator", stage2_evaluator,
                               "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    names = {"DDPM 10 steps, 6 rounds (--preset live)", "DDIM 10 steps, 8 rounds"}
    assert set(data["quality"]) == set(data["time"]["wall_s"]) == names
    assert all(w > 0 for w in data["time"]["wall_s"].values())
    for q in data["quality"].values():
        assert q["model"]["diversity"] > 0 and set(q["shuffled_audio"]) == {"fgd", "bc", "diversity", "wrist_loudness_r"}
        assert abs(q["ground_truth"]["fgd"]) < 1e-6

    # scripts/bench/stream.py --quick on the same run and evaluator: the latency row and the right-context table
    out = tmp_path / "stream.json"
    res = run_script("bench", ["stream", "--run", stage2 / "mmag", "--cache", stage2 / "cache", "--evaluator", stage2_evaluator,
                               "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    (lat,) = data["latency"]
    assert lat["frames"] == 120 and 0 < lat["p50_s"] <= lat["max_s"] < 60 and lat["window_compute_s"] > 0 and lat["chunk_features_s"] > 0
    (row,) = data["right_context"]
    assert row["right_context"] == "0.25 s" and 0 < row["joint_error_mm"] < 100 and row["fgd"] > 0 and 0 < row["bc"] < 2
    (hop,) = data["hops"]
    assert hop["hop"] == "0.5 s" and hop["hop_frames"] == 15 and hop["decoder_lookahead"] == 8 and 0 < hop["p50_s"] <= hop["max_s"]
    assert hop["algorithmic_max_s"] == pytest.approx((15 + 8) / 30, abs=1e-3)  # a hop and the decoders' look-ahead

    # scripts/bench/live_hubert.py --quick on the same run (its HuBERT): per-chunk cost, distance, the motion
    out = tmp_path / "live_hubert.json"
    res = run_script("bench", ["live_hubert", "--run", stage2 / "mmag", "--cache", stage2 / "cache", "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    assert [r["option"] for r in data["features"]] == ["per chunk, 2 s", "live, 2 s"]
    assert all(r["chunk_s"] > 0 and 0 < r["feature_distance"] < 10 for r in data["features"])
    scale, *motion = data["motion"]
    assert scale["joint_error_mm"] > 0 and [r["option"] for r in motion] == ["per chunk, 2 s", "live, 2 s"]
    assert all(0 < r["joint_error_mm"] < 1000 for r in motion)

    # scripts/bench/hints.py --quick on the same run: 2-s in-filling against free generation, the seams, the sampler alone
    out = tmp_path / "hints.json"
    res = run_script("bench", ["hints", "--run", stage2 / "mmag", "--cache", stage2 / "cache", "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["seeds"] == [0] and data["gt_speed_p99_m_per_s"] > 0
    model = data["models"]["this run"]
    row = model["in-filling"]["2 s"]
    errors = row["error_mm"]
    assert set(errors) == {"offset", "blend", "cut", "free", "interpolated", "vae_floor"}
    assert errors["blend"] == errors["cut"]  # blend leaves the spans as decoded
    assert all(0 < errors[k][p]["mean"] < 1000 for k in errors for p in ("upper", "hands", "lower", "all"))
    assert row["independent_of_span_content"] is True  # the spans zeroed give what the take itself gives
    assert all(row["ratio_to_free"][j]["n"] == data["sequences"] for j in ("offset", "blend", "cut"))
    assert all(row["seams"][j]["edges"] >= 2 * row["spans"] - data["sequences"] for j in ("offset", "blend", "cut"))
    alone = model["in-filling"]["sampler alone (2 s, join decode)"]
    assert all(alone["kept_vs_hint_deg"][p]["mean"] > 0 for p in ("upper", "hands", "lower"))  # the decode, not the hint's pose
    assert model["cost"]["seconds_hinted"] > 0 and "part hints" not in model

    # scripts/bench/heads.py --quick over the same stage 1 and evaluator: a DDPM and a flow stage 2 trained from one seed
    out = tmp_path / "heads.json"
    res = run_script("bench", ["heads", "--cache", stage2 / "cache", "--vae", stage2 / "vae", "--evaluator", stage2_evaluator,
                               "--runs", tmp_path / "heads", "--quick", "--time", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    assert set(data["quality"]) == {"DDPM 10 steps, 6 rounds (--preset live)", "flow, Euler 2 steps"}
    for row in data["quality"].values():
        assert row["fgd"]["mean"] > 0 and row["diversity"]["mean"] > 0 and 0 < row["infill_mm"]["mean"] < 1000
        assert len(row["per_seed"]) == 1 and row["fgd"]["se"] == 0
    assert data["quality"]["flow, Euler 2 steps"]["process"] == "flow"
    assert set(data["time"]["settings"]) == set(data["quality"])
    assert all(t["wall_s"] > 0 and t["window_s"] > 0 and t["vs_torch"] > 0 for t in data["time"]["settings"].values())


def test_bench_scaling_and_compile_cache_quick(stage2, tiny_corpus, tmp_path):
    wav = sorted((tiny_corpus / "wave16k").glob("*.wav"))[0]
    out = _bench(tmp_path, "scaling", "compile_cache", "--run", str(stage2 / "mmag"), "--audio", str(wav))
    rows = {r["size"]: r for r in out if r["section"] == "scaling"}  # one row per length
    assert set(rows) == {"5 s audio", "10 s audio"}
    assert all(r["value"] > 0 and r["peak_rss_mb"] > 0 for r in rows.values())
    cache = [r for r in out if r["section"] == "compile_cache"]
    assert [r["benchmark"].split("(")[1] for r in cache] == ["first process, empty cache)", "second process)"]  # --quick skips "cache off"
    assert all(r["value"] > 0 for r in cache)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")  # 3 epochs: a smoke run, not a fit
def test_context_probe_quick(stage2, tiny_corpus, tmp_path):
    """scripts/bench/context.py end to end at smoke size: one row per audio half-width, finite scores."""
    out = tmp_path / "probe.json"
    res = run_script("bench", ["context", "--run", stage2 / "mmag", "--data", tiny_corpus, "--windows", "2", "6", "--epochs", "3",
                               "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())["rows"]
    assert [r["window"] for r in rows] == [2, 6]
    for r in rows:
        assert -1 <= r["token_corr"] <= 1 and 0 < r["bc"] <= 1 and 0 < r["bc_shuffled"] <= 1
        assert len(r["wrist_speed_m15_to_15_step3"]) == 11


def test_held_out_bc_quick(stage2, tiny_corpus, tmp_path):
    """scripts/bench/held_out_bc.py end to end at smoke size: the larger corpus repeats the tiny one's clips, every
    sequence not trained on gets a finite gap; a corpus that is not synthetic is one line, exit 2."""
    script = ["held_out_bc", "--run", stage2 / "mmag"]
    out = tmp_path / "gaps.json"
    res = run_script("bench", [*script, "--data", tiny_corpus, "--minutes", "0.8", "--out", tmp_path / "more", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    gaps = json.loads(out.read_text())["gaps"]
    assert len(gaps) == 2 * 3 and all(-1 < g < 1 for g in gaps)  # 2 speakers x 4 clips, 1 each trained on
    assert "6 held-out sequences: BC gap" in res.stdout
    res = run_script("bench", [*script, "--data", tmp_path, "--out", tmp_path / "x"])
    assert res.returncode == 2 and "not a synthetic corpus" in res.stderr and res.stderr.count("\n") == 1


def test_bench_face_cost_tiny(tmp_path):
    """scripts/bench/face.py --cost at tiny size: body-only and body + face side by side, a window's time, generation
    and live latency for each."""
    out = tmp_path / "cost.json"
    res = run_script("bench", ["face", "--cost", "--sizes", "tiny", "--seconds", "4", "--json", out])
    assert res.returncode == 0, res.stderr[-2000:]
    rows = json.loads(out.read_text())["cost"]
    assert [r["parts"] for r in rows] == ["upper+hands+lower", "upper+hands+lower+face"]
    assert [r["token_dim"] for r in rows] == [48, 64]
    assert all(r["window_s"] > 0 and r["generate_s"] > 0 and r["p95_s"] >= r["p50_s"] > 0 for r in rows), rows


def test_bench_xpath_tiny(tmp_path):
    """scripts/bench/xpath.py on a small head: every library's row for each row count, against one floor."""
    out = tmp_path / "xpath.json"
    res = run_script("bench", ["xpath", "--rows", "1", "3", "--width", "64", "--depth", "1", "--token-dim", "8", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    rows = json.loads(out.read_text())
    steps = [r for r in rows if "library" in r]
    assert {r["rows"] for r in steps} == {1, 3} and len({r["library"] for r in steps}) >= 5
    assert all(r["ms_per_step"] > 0 and r["floor_ms"] > 0 and r["vs_floor"] > 0 for r in steps)
    meta = rows[-1]
    assert meta["weights_mb"] == round(4 * (64 * 8 + 2 * 64 * 64 + 16 * 64) / 1e6, 3)
    assert meta["weights_fit_in"] == "cache" and meta["memory_gb_per_s"] > 0 and meta["cache_gb_per_s"] > 0
    # the weights fit in cache: the floor reads them at the faster of the two
    assert meta["read_floor_ms"] == min(meta["read_floor_from_memory_ms"], meta["read_floor_from_cache_ms"])


def test_device_check_tiny(tmp_path):
    """scripts/bench/device.py at tiny size on the CPU (bf16 steps; parity has its own tests): the table
    has both train steps and both sampler rows."""
    out = tmp_path / "check.md"
    res = run_script("bench", ["device", "--tiny", "--dtypes", "bfloat16", "--skip-parity", "--out", out,
                               "--json", tmp_path / "check.json"])
    assert res.returncode == 0, res.stderr[-3000:]
    text = out.read_text()
    assert "| MTA-VAE train step, bfloat16" in text and "| MMAG train step, bfloat16" in text
    assert "sampler, one window" in text and "sampler, 5 s of speech" in text
    rows = json.loads((tmp_path / "check.json").read_text())["rows"]
    steps = [r for r in rows if "windows_per_s" in r]
    assert len(steps) == 2 and all(r["windows_per_s"] > 0 and 0 < r["tflops_per_s"] < 1e4 for r in steps)
    (window,) = [r for r in rows if r["what"].startswith("sampler, one window")]
    assert window["kernels_per_window"] > 0 and window["kernels_per_window_one_phase"] > 0  # the tiny sampler runs one phase
    # a budget that fits nothing skips every phase, says so in the table, and still writes it
    res = run_script("bench", ["device", "--tiny", "--budget", "0", "--out", out])
    assert res.returncode == 0, res.stderr[-3000:]
    text = out.read_text()
    assert "Skipped: train float32 (budget: 0 s left" in text and "Skipped: parity" in text and "| step | windows/s |" in text


def test_bench_web_long_session_quick(stage2, tiny_corpus, tmp_path):
    """``bench web --hour``: one live session through ``magjax serve`` (the tiny run), faster than real time;
    every frame comes back and the server's resident memory is flat after the first minute."""
    wav = sorted((tiny_corpus / "wave16k").glob("*.wav"))[0]
    out = tmp_path / "hour.json"
    res = run_script("bench", ["web", "--run", stage2 / "mmag", "--audio", wav, "--hour", "2", "--every", "1", "--json", out])
    assert res.returncode == 0, res.stderr[-2000:]
    rows = json.loads(out.read_text())
    assert [r["audio_min"] for r in rows] == [1, 2]
    assert all(r["frames"] >= (r["audio_min"] * 60 - 5) * 30 for r in rows)  # the stream kept pace with what was sent
    # a minute more holds nothing more (a stream keeping its audio would add 3.7 MB; RSS varies by < 1 MB)
    assert rows[-1]["rss_mb"] - rows[0]["rss_mb"] < 2.5, rows


@pytest.mark.slow
def test_export_quick(tmp_path):
    """scripts/bench/export.py --quick: every format's time and the retargeting error of every test avatar."""
    out = tmp_path / "export.json"
    res = run_script("bench", ["export", "--quick", "--json", out])
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text())
    assert {r["format"] for r in data["time"]} >= {"BVH", "GLB, bone figure", "GLB, avatar vrm0", "GLB, avatar mixamo-1000-nodes"}
    assert all(r["seconds"] > 0 and r["megabytes"] > 0 and r["peak_alloc_mb"] > 0 for r in data["time"])
    angles = [r for r in data["error"] if "max_deg" in r]
    assert len(angles) == 16 and all(0 <= r["max_deg"] < 1 for r in angles)  # 4 limb groups on each of 4 avatars
