"""Stage 2: masks, the fusion block, MMAG's masking semantics, training through the CLI, long-form generation."""

import itertools
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from magjax.cli import main
from magjax.models import masking
from magjax.models.configs import DiffLossConfig, FusionConfig, MMAGConfig
from magjax.models.fusion import Fusion
from magjax.models.mar import MMAG
from magjax.readers.beat2 import load_motion
from magjax.train.metrics import read_metrics


def test_training_masks_are_static_and_spare_the_seeds():
    f = jax.jit(lambda k: masking.training_mask(k, 8, 64, n_seed=4))
    for s in range(5):
        m = np.asarray(f(jax.random.key(s)))
        assert m.shape == (8, 64) and not m[:, :4].any()
        n = m.sum(1)
        assert np.all(n == n[0]) and 0.7 * 60 <= n[0] <= 60  # one MAR rate per batch, in [0.7, 1]
    cos = np.asarray(masking.training_mask(jax.random.key(0), 256, 32, schedule="cosine")).sum(1)
    assert cos.min() >= 1 and cos.max() <= 32 and cos.std() > 3  # per-row MaskGIT rates


def test_span_masks_hide_one_stretch_of_the_free_tokens():
    """``span_mask``: one contiguous hidden run per row, never over the seeds, of every length 1 .. free, half
    of them ending at the window's end (a stream's next hop); with ``span_prob`` a share of a batch's rows
    takes it instead of MAR's mask."""
    m = np.asarray(jax.jit(lambda k: masking.span_mask(k, 2000, 16, n_seed=4))(jax.random.key(0)))
    assert not m[:, :4].any() and m.any(1).all()
    starts, ends = m.argmax(1), 16 - m[:, ::-1].argmax(1)
    assert np.array_equal(m.sum(1), ends - starts)  # contiguous
    assert set(m.sum(1)) == set(range(1, 13)) and 0.5 < (ends == 16).mean() < 0.65  # half at the end, plus the rest by chance
    assert (starts[ends < 16] > 4).any()  # in-filling spans between known tokens

    from magjax.models.configs import MTAVAEConfig, VAEConfig
    from magjax.train.configs import MMAGTrainConfig
    from magjax.train.mmag_task import MMAGTask
    from magjax.train.vae_task import MTAVAETask

    vae = MTAVAETask(MTAVAEConfig(vae=VAEConfig(width=16, layers=1, latent_dim=2), align_audio=False, align_text=False))
    cfg = MMAGConfig(token_dim=6, length=64, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=2,
                     fusion=FusionConfig(width=16, low_dim=5, text=False, heads=2), diffloss=DiffLossConfig(width=16, depth=1))
    rows = []
    for prob in (0.0, 0.5):
        task = MMAGTask(cfg, MMAGTrainConfig(span_prob=prob), vae, None, latent_scale=1.0)
        mask = np.asarray(task.draws_of_shape(jax.random.key(3), 400, 64)["mask"])
        rows.append((mask.sum(1) < 0.7 * 60).mean())  # fewer hidden than MAR's least: a span
        assert not mask[:, :4].any()
    assert rows[0] == 0 and 0.3 < rows[1] < 0.5


def test_unmask_schedule_reveals_everything_monotonically():
    left = [int(masking.unmask_schedule(s, 8, 60)) for s in range(8)]
    assert left[-1] == 0 and all(a >= b for a, b in itertools.pairwise(left)) and left[0] < 60 and left[-2] >= 1


def test_orders_are_permutations_with_seeds_last():
    o = np.asarray(masking.random_orders(jax.random.key(1), 4, 10, n_seed=3))
    assert all(sorted(r) == list(range(10)) for r in o) and set(o[:, -3:].ravel()) == {0, 1, 2}
    r = np.asarray(masking.ranks(jnp.asarray(o)))
    assert all(o[b, r[b, i]] == i for b in range(4) for i in range(10))


@pytest.mark.parametrize("kind,hubert,text", [("hgat", 12, True), ("hgat", 0, True), ("hgat", 12, False), ("mlp", 12, True)])
def test_fusion_variants(kind, hubert, text):
    cfg = FusionConfig(kind=kind, width=16, low_dim=5, hubert_dim=hubert, text=text, vocab_size=20, text_dim=8, heads=2,
                       local_window=2)
    rng = np.random.default_rng(0)
    low, hub = rng.normal(size=(2, 10, 5)).astype(np.float32), rng.normal(size=(2, 10, 12)).astype(np.float32)
    words = rng.integers(0, 20, size=(2, 10))
    params = Fusion(cfg).init(jax.random.key(0), low, hub, words)
    out = Fusion(cfg).apply(params, low, hub, words)
    assert out.shape == (2, 10, 16) and np.all(np.isfinite(out))
    assert ("local_attn" in params["params"]) == (kind == "hgat" and hubert > 0)
    assert ("word_embed" in params["params"]) == text
    if kind == "hgat" and hubert:  # the local attention alone: a HuBERT frame beyond the window cannot reach frame 0
        from magjax.models.layers import Block, band_mask

        blk = Block(16, 2)
        a, h = rng.normal(size=(2, 10, 16)).astype(np.float32), rng.normal(size=(2, 10, 16)).astype(np.float32)
        bp = blk.init(jax.random.key(1), a, band_mask(10, 2), kv=h)
        far = h.copy()
        far[:, 9] += 10.0 * rng.normal(size=16)  # not a constant shift: the kv LayerNorm would remove that
        y, y_far = (np.asarray(blk.apply(bp, a, band_mask(10, 2), kv=k)) for k in (h, far))
        np.testing.assert_allclose(y_far[:, :7], y[:, :7], rtol=1e-5, atol=1e-6)
        assert np.abs(y_far[:, 7:] - y[:, 7:]).max() > 1e-3


@pytest.mark.parametrize("positions", ["sincos", "none"])
def test_fusion_knows_the_time_order_of_its_frames(positions):
    """With positions the merge attention can tell where in time a feature is (what places a beat on an
    accent a few frames away); without them it is permutation-equivariant over frames."""
    cfg = FusionConfig(width=16, low_dim=5, hubert_dim=0, text=False, heads=2, positions=positions)
    low = np.random.default_rng(0).normal(size=(1, 12, 5)).astype(np.float32)
    perm = np.random.default_rng(1).permutation(12)
    params = Fusion(cfg).init(jax.random.key(0), low)
    out, out_perm = np.asarray(Fusion(cfg).apply(params, low)), np.asarray(Fusion(cfg).apply(params, low[:, perm]))
    if positions == "none":
        np.testing.assert_allclose(out_perm, out[:, perm], rtol=1e-4, atol=1e-5)
    else:
        assert np.abs(out_perm - out[:, perm]).max() > 1e-2


def _small_mmag(**extra):
    """(params, jitted apply, cond, tokens [2, 12, 6], mask with tokens 5.. hidden, rng) of a small MMAG."""
    cfg = MMAGConfig(token_dim=6, length=12, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=3,
                     fusion=FusionConfig(width=16, low_dim=4, text=False, heads=2),
                     diffloss=DiffLossConfig(width=16, depth=1, learn_sigma=False), **extra)
    rng = np.random.default_rng(0)
    tokens = rng.normal(size=(2, 12, 6)).astype(np.float32)
    mask = np.zeros((2, 12), bool)
    mask[:, 5:] = True
    low = rng.normal(size=(2, 12, 4)).astype(np.float32)
    model = MMAG(cfg)
    params = jax.jit(model.init, static_argnames="method")(jax.random.key(0), tokens, mask, low, None, None, np.zeros(2, np.int32),
                                                             np.zeros(2, bool), method=MMAG.init_all)
    apply = jax.jit(model.apply, static_argnames="method")  # one program per method, not every op eagerly
    return params, apply, apply(params, low, None, None, method=MMAG.condition), tokens, mask, rng


def test_hidden_tokens_do_not_leak_into_the_condition():
    params, apply, cond, tokens, mask, rng = _small_mmag()
    z = apply(params, tokens, mask, cond, np.asarray([0, 2]), np.zeros(2, bool))
    other = tokens.copy()
    other[:, 5:] = rng.normal(size=(2, 7, 6))  # change only hidden tokens
    z2 = apply(params, other, mask, cond, np.asarray([0, 2]), np.zeros(2, bool))
    np.testing.assert_allclose(np.asarray(z), np.asarray(z2), rtol=1e-5, atol=1e-6)
    visible = tokens.copy()
    visible[:, 0] += 1.0  # a visible token does change it
    z3 = apply(params, visible, mask, cond, np.asarray([0, 2]), np.zeros(2, bool))
    assert np.abs(np.asarray(z3) - np.asarray(z)).max() > 1e-3
    z4 = apply(params, tokens, mask, cond, np.asarray([1, 1]), np.zeros(2, bool))  # the speaker matters
    assert np.abs(np.asarray(z4) - np.asarray(z)).max() > 1e-4


def test_the_train_step_takes_its_normalisation_as_input():
    """The latent and feature normalisation are inputs of the compiled step, not constants in it: runs of one
    configuration on other data lower to the same program (one compile, and the compilation cache serves both)."""
    from magjax.models.configs import MTAVAEConfig, VAEConfig
    from magjax.train.configs import MMAGTrainConfig
    from magjax.train.mmag_task import MMAGTask
    from magjax.train.vae_task import MTAVAETask

    vae = MTAVAETask(MTAVAEConfig(vae=VAEConfig(width=16, layers=1, latent_dim=4), parts=("lower",), align_audio=False,
                                  align_text=False))
    cfg = MMAGConfig(token_dim=4, length=16, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=2,
                     fusion=FusionConfig(width=16, low_dim=5, text=False, heads=2), diffloss=DiffLossConfig(width=16, depth=1))
    batch = {"lower": np.zeros((2, 16, 61), np.float32), "mfcc": np.zeros((2, 16, 3), np.float32),
             "onset_amp": np.zeros((2, 16, 2), np.float32), "speaker": np.zeros(2, np.int32)}
    vae_params = jax.eval_shape(vae.init_params, jax.random.key(0), batch)
    programs = []
    for k in range(2):
        rng = np.random.default_rng(k)
        task = MMAGTask(cfg, MMAGTrainConfig(), vae, vae_params, latent_scale=rng.uniform(0.5, 2, 4), latent_shift=rng.normal(size=4),
                        feature_shift=rng.normal(size=5), feature_scale=rng.uniform(0.5, 2, 5))
        params = jax.eval_shape(task.init_params, jax.random.key(1), batch)
        programs.append(jax.jit(task.loss).lower(params, task.frozen, batch, jax.random.key(2)).as_text())
    assert programs[0] == programs[1]


def test_stage2_trains_and_its_loss_falls(stage2):
    rows = read_metrics(str(stage2 / "mmag" / "metrics.jsonl"))
    assert rows[-1]["step"] == 80
    assert np.mean([r["loss"] for r in rows[-3:]]) < 0.6 * rows[0]["loss"]
    assert 0.6 < rows[-1]["mask_rate"] <= 1.0


@pytest.mark.slow
def test_generate_long_form_from_a_wav(stage2, tiny_corpus, tmp_path):
    import soundfile

    audio, _ = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")
    long = np.concatenate([audio, audio, audio[: 16000 * 5]])  # 29 s: several windows plus a partial one
    wav = tmp_path / "speech_44k_stereo.wav"
    import librosa

    up = librosa.resample(long, orig_sr=16000, target_sr=44100)
    soundfile.write(wav, np.stack([up, up], -1), 44100)
    args = ["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(wav), "--speaker", "bravo", "--num-iter", "3",
            "--steps", "5", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "a.npz"), "--seed", "1"]) == 0
    assert main(args + ["--out", str(tmp_path / "b.npz"), "--seed", "1"]) == 0
    assert main(args + ["--out", str(tmp_path / "c.npz"), "--seed", "2"]) == 0
    a, b, c = (load_motion(tmp_path / f"{k}.npz") for k in "abc")
    assert a.num_frames == int(len(long) / 16000 * 30) == 870 and a.poses.shape == (870, 165)
    assert np.all(np.isfinite(a.poses)) and a.trans.shape == (870, 3) and a.expressions.shape == (870, 100)
    # the sampler stays in the data's range (unclipped, the first DDPM step of a tiny model explodes to
    # |trans| ~ 1e3 m; an 80-step model with the clip stays within metres; see Diffusion.p_mean_variance)
    assert np.abs(a.trans).max() < 50.0
    np.testing.assert_array_equal(a.poses, b.poses)  # deterministic for a seed
    assert np.abs(a.poses - c.poses).max() > 1e-3  # another seed, another sample
    with np.load(tmp_path / "a.npz") as d:
        assert int(d["mocap_frame_rate"]) == 30 and str(d["model"]) == "smplx2020"
    text = args + ["--out", str(tmp_path / "t.npz"), "--seed", "1", "--method", "ddim", "--transcript", "so this is what we do " * 20]
    assert main(text) == 0
    t = load_motion(tmp_path / "t.npz")
    assert t.num_frames == 870 and np.all(np.isfinite(t.poses)) and np.abs(t.trans).max() < 50.0
    assert np.abs(t.poses - a.poses).max() > 1e-3
    seeded = args + ["--out", str(tmp_path / "s.npz"), "--seed", "1", "--seed-motion",
                     str(tiny_corpus / "smplxflame_30" / "2_bravo_0_1_1.npz")]
    assert main(seeded) == 0
    assert np.abs(load_motion(tmp_path / "s.npz").poses - a.poses).max() > 1e-3  # the seed changes the continuation


_NO_TORCH = """
import importlib.abc, sys
class NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "transformers", "smplx"):
            raise ModuleNotFoundError(f"No module named {name!r} (hidden by the test)")
sys.meta_path.insert(0, NoTorch())
from magjax.cli import main
rc = main(sys.argv[1:])
leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("torch", "transformers", "smplx"))
print("leaked:", leaked)
sys.exit(rc if not leaked else 3)
"""


@pytest.mark.slow
def test_generate_runs_without_torch(stage2, tiny_corpus, tmp_path):
    """The whole generation path (HuBERT included, Flax) with torch, transformers and smplx unimportable,
    and the same numbers as with them (the torch HuBERT backend's agreement is in test_hubert)."""
    import subprocess
    import sys

    meta = json.loads((stage2 / "cache" / "manifest.json").read_text())
    assert "hubert" in meta["features"] and meta["features"]["hubert"]["provenance"]["extractor"].endswith("(Flax)")
    args = ["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav"),
            "--num-iter", "2", "--steps", "3", "--no-progress", "--seed", "3"]
    res = subprocess.run([sys.executable, "-c", _NO_TORCH, *args, "--out", str(tmp_path / "free.npz")], capture_output=True, text=True,
                         env={**os.environ,
                              "PYTHONPATH": os.pathsep.join([str(pathlib.Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")])})
    assert res.returncode == 0, res.stderr[-2000:]
    assert "leaked: []" in res.stdout
    assert main(args + ["--out", str(tmp_path / "with.npz")]) == 0
    np.testing.assert_allclose(load_motion(tmp_path / "free.npz").poses, load_motion(tmp_path / "with.npz").poses, atol=1e-5)


def test_wrong_checkpoint_kinds_are_named(stage2, tmp_path, capsys):
    assert main(["train", "mmag", "--config", "configs/mag_beat2.py:mag,tiny", "--data", str(stage2 / "cache"), "--vae",
                 str(stage2 / "mmag"), "--workdir", str(tmp_path / "w"), "--no-progress"]) == 2
    assert "stage 2 needs a stage-1" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluator_trains_and_evaluate_prints_the_table(stage2, stage2_evaluator, tmp_path, capsys):
    import json

    rows = read_metrics(str(stage2_evaluator / "metrics.jsonl"))  # the fixture's 30 steps: the demo's evaluator
    assert rows[-1]["rec_l1"] < 0.8 * rows[0]["rec_l1"]
    capsys.readouterr()
    out = tmp_path / "eval"
    assert main(["evaluate", "--checkpoint", str(stage2 / "mmag"), "--data", str(stage2 / "cache"), "--evaluator", str(stage2_evaluator),
                 "--controls", "--num-iter", "2", "--steps", "3", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "FGD x10" in printed and "BC x10" in printed and "| MAG (this checkpoint) |" in printed
    report = json.loads((out / "evaluation.json").read_text())
    by = {r["name"].split(" (")[0].split(",")[0]: r for r in report["rows"]}
    assert set(by) == {"MAG", "same model", "mean pose", "random training windows 64 frames", "ground truth"} or len(by) == 5
    assert report["rows"][1]["name"] == "same model, audio and words shuffled by phrase"
    assert len(report["shuffle"]) == len(report["sequences"]) and set(report["shuffle"]) <= {"phrases", "seconds"}
    gt, still = report["rows"][-1], next(r for r in report["rows"] if r["name"].startswith("mean pose"))
    assert abs(gt["fgd"]) < 1e-6 and still["fgd"] > 1e-4  # FGD of the test set with itself is 0; a still pose is far
    assert still["bc"] == 0.0 and still["diversity"] == 0.0  # no motion: no beats, no spread
    assert all(0.0 <= r["bc"] <= 1.0 for r in report["rows"]) and report["rows"][0]["diversity"] > 0
    assert report["evaluator"].startswith("magjax evaluator") and (out / "evaluation.png").stat().st_size > 10_000
    # EMAGE's protocol by default: the scored frames are what its test loop generates, the ground truth cut to them
    from magjax.eval.evaluate import scored_frames

    assert report["protocol"] == "emage" and report["window"]["first_window_seed"] == "ground truth"
    L, s = report["window"]["length"], report["window"]["seed_frames"]
    assert report["frames"] == [scored_frames(t, t * 16000 // 30, protocol="emage", length=L, n_seed=s)
                                for t in report["frames_in_files"]]
    assert all(f < t for f, t in zip(report["frames"], report["frames_in_files"], strict=True))
    assert "protocol emage" in printed and report["setting"]["bc_audio"] == "emage"
    assert set(report["timing"]) == {"generation_s", "scoring_s"}
    assert main(["evaluate", "--checkpoint", str(stage2 / "mmag"), "--data", str(stage2 / "cache"), "--evaluator", str(stage2_evaluator),
                 "--protocol", "full", "--setting", "beat2-new", "--num-iter", "2", "--steps", "3", "--out", str(tmp_path / "full"),
                 "--no-progress"]) == 0
    full = json.loads((tmp_path / "full" / "evaluation.json").read_text())
    assert full["protocol"] == "full" and full["frames"] == full["frames_in_files"] and full["setting"]["threshold"] == 0.1
    assert full["window"]["first_window_seed"] == "rest pose" and "protocol full" in capsys.readouterr().out
    # a stage-1 checkpoint reports reconstruction (Rec) too
    assert main(["evaluate", "--checkpoint", str(stage2 / "vae"), "--data", str(stage2 / "cache"), "--evaluator", str(stage2_evaluator),
                 "--out", str(tmp_path / "eval1"), "--no-progress"]) == 0
    assert "Rec (rot6d MSE)" in capsys.readouterr().out
    assert json.loads((tmp_path / "eval1" / "evaluation.json").read_text())["protocol"] == "full"  # stage 1 scores every frame
    # wrong evaluator: named, one line
    assert main(["evaluate", "--checkpoint", str(stage2 / "mmag"), "--data", str(stage2 / "cache"), "--evaluator", str(stage2 / "mmag"),
                 "--no-progress"]) == 2
    assert "a 'mmag' checkpoint; --evaluator needs" in capsys.readouterr().err


def test_chunked_decode_equals_whole_decode(stage2):
    from magjax.generation.generator import Generator
    from magjax.trained.model import codec_programs

    gen = Generator.load(str(stage2 / "mmag"))
    decoder = codec_programs(gen.model.codec.cfg)[1]  # shared in the process: count the programs this test adds
    programs = decoder._cache_size()
    tokens = np.random.default_rng(0).normal(size=(700, gen.model.cfg.token_dim)).astype(np.float32)
    whole = gen.decode(tokens)
    chunked = gen.decode_chunked(tokens, chunk=200, context=32)
    for k in whole:
        np.testing.assert_allclose(chunked[k], whole[k], rtol=1e-5, atol=1e-5)
    # padding is masked: the one-call decode (700 tokens padded to 768) equals the unpadded model
    codec = gen.model.codec
    raw = codec.decode_fn(codec.params, codec.norm, jnp.asarray(tokens)[None], None)
    for k in whole:
        np.testing.assert_allclose(whole[k], np.asarray(raw[k][0]), rtol=1e-5, atol=1e-5)
    # every length decodes chunked through one program: 264 tokens per call (and 768 for the one-call decode)
    for n in (333, 90, 201):
        part = gen.decode_chunked(tokens[:n], chunk=200, context=32)
        for k in whole:
            np.testing.assert_allclose(part[k][: n - 40], whole[k][: n - 40], rtol=1e-5, atol=1e-5)
    assert gen._jitted["decode"] is decoder and decoder._cache_size() - programs <= 2


def test_generate_batch_over_a_folder_reports_bad_files_and_goes_on(stage2, tiny_corpus, tmp_path, capsys):
    import shutil

    src = tmp_path / "wavs"
    src.mkdir()
    for clip in ("1_alpha_0_1_1", "2_bravo_0_2_2"):
        shutil.copy(tiny_corpus / "wave16k" / f"{clip}.wav", src / f"{clip}.wav")
    (src / "broken.wav").write_bytes(b"not audio at all")
    (src / "empty.wav").write_bytes(b"")
    (src / "notes.txt").write_text("ignored")
    out = tmp_path / "out"
    code = main(["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(src), "--out", str(out), "--num-iter", "2",
                 "--steps", "3", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1
    assert sorted(p.name for p in out.iterdir()) == ["1_alpha_0_1_1.npz", "2_bravo_0_2_2.npz"]
    assert load_motion(out / "1_alpha_0_1_1.npz").num_frames == 360
    errors = [ln for ln in captured.err.splitlines() if ln.startswith("magjax: error:")]
    assert len(errors) == 2 and any("broken.wav" in e for e in errors) and any("empty.wav" in e for e in errors)
    assert "2 of 4 files generated" in captured.out


@pytest.mark.slow
def test_generation_streams_its_features_chunk_by_chunk(stage2, tiny_corpus, tmp_path, monkeypatch):
    """Block size does not change the motion; chunked features tile every frame; the working memory of the
    feature path stays bounded by a chunk (tracemalloc sees numpy's buffers), not by the file."""
    import tracemalloc

    import soundfile

    from magjax.generation.generator import Generator
    from magjax.generation.sampling import SamplerConfig
    from magjax.readers.audio import AudioStream

    gen = Generator.load(str(stage2 / "mmag"))
    monkeypatch.setattr(Generator, "CHUNK_FRAMES", 150)  # 5-s chunks, so a 24-s clip crosses several
    audio, _ = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")
    wav = tmp_path / "two.wav"
    soundfile.write(wav, np.concatenate([audio, audio]), 16000, subtype="FLOAT")
    stream = AudioStream(wav, block_seconds=0.7)
    kw = dict(speaker=0, seed=1, sampler=SamplerConfig(num_iter=2, diffusion_steps="3"))
    a = gen.generate_blocks(stream.blocks(), len(stream), **kw)
    b = gen.generate(np.concatenate([audio, audio]), **kw)
    np.testing.assert_array_equal(a.poses, b.poses)
    n = int(len(stream) / 16000 * 30)
    chunks = list(gen.feature_chunks(stream.blocks(), len(stream), n))
    assert [f0 for f0, _ in chunks] == list(range(0, n, 150)) and sum(len(c["mfcc"]) for _, c in chunks) == n
    whole = gen.features(np.concatenate([audio, audio]), n)
    monkeypatch.setattr(Generator, "CHUNK_FRAMES", 1800)
    single = gen.features(np.concatenate([audio, audio]), n)  # one chunk: the whole-file computation
    for k in ("mfcc", "onset_amp"):
        assert whole[k].shape == single[k].shape
    assert np.median(np.abs(whole["mfcc"] - single["mfcc"])) < 1e-4  # equal away from top_db clipping in silence
    np.testing.assert_array_equal(whole["onset_amp"][:, 1], single["onset_amp"][:, 1])  # the amplitude envelope is local
    # 1 and 4 minutes of audio in 10-s chunks: the feature path's peak stays that of a chunk (the whole-file
    # path would grow 4x: the 4-min file alone is 15 MB as float32)
    monkeypatch.setattr(Generator, "CHUNK_FRAMES", 300)
    peaks = []
    for minutes in (1, 4):
        path = tmp_path / f"{minutes}min.wav"
        soundfile.write(path, np.tile(audio, int(np.ceil(minutes * 60 * 16000 / len(audio))))[: minutes * 60 * 16000], 16000,
                        subtype="PCM_16")
        stream = AudioStream(path, block_seconds=5.0)
        n = int(len(stream) / 16000 * 30)
        tracemalloc.start()
        frames = sum(len(c["mfcc"]) for _, c in gen.feature_chunks(stream.blocks(), len(stream), n))
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert frames == n == minutes * 1800
    assert peaks[1] < 1.25 * peaks[0], f"feature memory grew with the file: {peaks[0] / 1e6:.1f} -> {peaks[1] / 1e6:.1f} MB"


def test_latent_tokens_are_standardised_per_dimension(stage2):
    """Stage 2's tokens: every latent dimension at mean 0 / std 1 over the training windows (the three part
    VAEs' latents differ in scale; one MAR-style constant let the smallest part's decoder turn the head's
    errors into jitter), recorded in the checkpoint, and decoding inverts the normalisation."""
    from magjax.data.cache import FeatureCache
    from magjax.data.loader import WindowSource
    from magjax.generation.generator import Generator
    from magjax.train.mmag_task import estimate_latent_norm
    from magjax.train.runs import load_run

    gen = Generator.load(str(stage2 / "mmag"))
    task = load_run(str(stage2 / "mmag")).task  # the training task: its encoders' latents
    src = WindowSource(FeatureCache(str(stage2 / "cache")), "train", task.vae.cfg.parts)
    batch = src.read(np.arange(len(src)))
    tokens = np.asarray(task.latents(task.frozen["vae"], {p: jnp.asarray(batch[p]) for p in task.vae.cfg.parts}))
    flat = tokens.reshape(-1, tokens.shape[-1])
    np.testing.assert_allclose(flat.mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(flat.std(0), 1.0, atol=1e-3)
    raw = flat / task.latent_scale + task.latent_shift
    assert raw.std(0).max() > 2 * raw.std(0).min()  # the raw dimensions really differ in scale
    np.testing.assert_allclose(np.asarray(task.from_tokens(task.to_tokens(jnp.asarray(raw)))), raw, rtol=1e-5, atol=1e-5)
    assert np.any(task.latent_shift != 0)  # recorded in the checkpoint, and what Generator.load took:
    np.testing.assert_array_equal(gen.model.codec.latent_shift, task.latent_shift)
    np.testing.assert_array_equal(gen.model.codec.latent_scale, task.latent_scale)
    shift, scale = estimate_latent_norm(task.vae, task.frozen["vae"], FeatureCache(str(stage2 / "cache")), "scalar")
    assert np.all(shift == 0) and np.ptp(scale) == 0


def test_audio_features_are_standardised_per_dimension(stage2):
    """The fusion block's low-level inputs (MFCC, onset/amplitude) at mean 0 / std 1 over the training
    frames (raw MFCC c0 is hundreds, onset strengths below 1: the first Dense saw the onsets drowned),
    recorded in the checkpoint and applied by generation; a checkpoint without them reads raw features."""
    from magjax.data.cache import FeatureCache
    from magjax.generation.generator import Generator
    from magjax.train.mmag_task import build_task, estimate_feature_norm

    cache = FeatureCache(str(stage2 / "cache"))
    gen = Generator.load(str(stage2 / "mmag"))
    model = gen.model
    raw = np.concatenate([np.asarray(cache.array("train", "mfcc")), np.asarray(cache.array("train", "onset_amp"))], axis=1)
    assert raw.std(0).max() > 50 * raw.std(0).min()  # the raw dimensions really differ in scale
    low, _, _ = model.audio_text({"mfcc": cache.array("train", "mfcc")[None], "onset_amp": cache.array("train", "onset_amp")[None]})
    low = np.asarray(low[0])
    np.testing.assert_allclose(low.mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(low.std(0), 1.0, atol=1e-3)
    shift, scale = estimate_feature_norm(cache, "dim", max_frames=len(raw) // 4)  # subsampled: close to the full estimate
    np.testing.assert_array_less(np.abs(shift - model.features.feature_shift) * model.features.feature_scale, 0.3)
    shift, scale = estimate_feature_norm(cache, "none")
    assert np.all(shift == 0) and np.all(scale == 1)
    # what a checkpoint without recorded feature statistics loads as: the raw features
    from magjax.train.runs import load_run

    run = load_run(str(stage2 / "mmag"))
    eff = run.meta["config"]["effective"]
    assert len(eff["feature_shift"]) == len(eff["feature_scale"]) == raw.shape[1]
    stage1 = load_run(eff["vae"])
    old, _ = build_task(run.config, cache, stage1.task, stage1.params, eff["vae"], latent_scale=eff["latent_scale"],
                        latent_shift=eff["latent_shift"], feature_shift=0.0, feature_scale=1.0)
    np.testing.assert_allclose(np.asarray(old.audio_text({"mfcc": raw[None, :, :-2], "onset_amp": raw[None, :, -2:]})[0][0]), raw,
                               rtol=1e-6)
    with pytest.raises(ValueError, match="feature_shift"):
        build_task(run.config, cache, stage1.task, stage1.params, eff["vae"], latent_scale=eff["latent_scale"],
                   feature_shift=[0.0, 1.0], feature_scale=1.0)


def test_text_drop_trains_some_windows_without_their_words(stage2):
    """``text_drop``: the drawn rows see "no transcript" (every frame PAD, what generation without
    --textgrid / --transcript feeds), exactly as if their words were PAD; the other draws do not change."""
    import dataclasses

    from magjax.data.cache import FeatureCache
    from magjax.data.loader import WindowSource
    from magjax.features.text import PAD
    from magjax.train.runs import load_run

    run = load_run(str(stage2 / "mmag"))
    task = run.task
    src = WindowSource(FeatureCache(str(stage2 / "cache")), "train", task.fields)
    batch = {k: jnp.asarray(v) for k, v in src.read(np.arange(4)).items()}
    assert (np.asarray(batch["word_ids"]) != PAD).any()
    key, b, l = jax.random.key(5), 4, task.cfg.length

    def draws(rate, rows=b):
        task.tcfg = dataclasses.replace(task.tcfg, text_drop=rate)
        return task.draws_of_shape(key, rows, l)

    off, on = draws(0.0), draws(1.0)
    assert not np.asarray(off["text_drop"]).any() and np.asarray(on["text_drop"]).all()
    for k in ("mask", "drop", "t", "noise"):  # the option adds a draw without moving the others
        np.testing.assert_array_equal(np.asarray(off[k]), np.asarray(on[k]))
    assert 0.2 < np.asarray(draws(0.3, rows=400)["text_drop"]).mean() < 0.4
    jitted = jax.jit(lambda bt, d: task.loss_given(run.params, task.frozen, bt, d)[0])  # one compile, four calls
    loss = lambda bt, d: float(jitted(bt, d))
    unworded = dict(batch, word_ids=jnp.full_like(batch["word_ids"], PAD))
    assert loss(batch, on) == pytest.approx(loss(unworded, off), rel=1e-6)
    assert loss(batch, on) != pytest.approx(loss(batch, off), rel=1e-4)


def test_batched_generation_equals_each_sequence_alone(stage2, tiny_corpus):
    """Files of different lengths and samples of one file share sampler calls (windows in lockstep, ended
    ones riding along): each motion is what it gets alone at its seed; a request that cannot run fails alone."""
    import soundfile

    from magjax.core.errors import ModelFileError
    from magjax.generation.generator import Generator, Request
    from magjax.generation.sampling import SamplerConfig

    gen = Generator.load(str(stage2 / "mmag"))
    # 10 diffusion steps, not 3: a batch of 3 rows and a batch of 1 run different GEMM blockings, so the
    # condition differs in the last bit (~7e-7), and a 3-step chain's first x0 estimate (abar ~ 2e-9)
    # multiplies that by ~1e3 (4e-4 in the tokens on an AMD EPYC), beyond what "the same motion" can mean
    scfg = SamplerConfig(num_iter=2, diffusion_steps="10")
    programs = gen.window_sampler(scfg)._cache_size()  # shared in the process: count the programs this test adds
    audio, _ = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_1_1.wav", dtype="float32")
    cuts = [audio, audio[: 7 * 16000], audio[: 3 * 16000], audio]  # 12, 7 and 3 s; the last a second sample
    reqs = [Request([a], len(a), 0, None, seed) for a, seed in zip(cuts, (0, 1, 2, 5), strict=True)]
    bad = Request([audio], len(audio), 0, None, 0, n_frames=0)  # no frames: it fails alone
    results = dict(gen.iter_many([*reqs, bad], sampler=scfg, batch_size=3))
    assert isinstance(results[4], ModelFileError) and "n_frames" in str(results[4])
    for i, r in enumerate(reqs):
        alone = gen.generate_blocks(r.blocks, r.n_samples, speaker=0, seed=r.seed, sampler=scfg)
        assert results[i].num_frames == alone.num_frames == int(len(cuts[i]) / 16000 * 30)
        np.testing.assert_allclose(results[i].poses, alone.poses, rtol=1e-4, atol=1e-4)
    assert np.abs(results[0].poses - results[3].poses).max() > 1e-2  # another seed, another motion
    # by length: (12 s, 12 s, 7 s) then (3 s, the failed one, which runs no row) -> batches of 3 and 1; alone: 1
    assert gen.window_sampler(scfg)._cache_size() - programs <= 2


def test_part_hints_model_reads_the_given_parts_only():
    """``part_hints``: a hidden token's given parts enter the encoder (changing them changes z), its other
    channels do not (changing them changes nothing), and no given part is the model without hints."""
    params, apply, cond, tokens, mask, _ = _small_mmag(part_hints=True)
    assert params["params"]["part_embed"]["kernel"].shape == (3, 16)
    spk, drop = np.asarray([0, 2]), np.zeros(2, bool)
    given = np.zeros((2, 12, 3), bool)
    given[:, 5:, 1] = True  # the middle part (channels 2-3) of every hidden token
    z = np.asarray(apply(params, tokens, mask, cond, spk, drop, given=given))
    other = tokens.copy()
    other[:, 5:, [0, 1, 4, 5]] += 1.0  # the parts not given
    np.testing.assert_allclose(np.asarray(apply(params, other, mask, cond, spk, drop, given=given)), z, rtol=1e-5, atol=1e-6)
    moved = tokens.copy()
    moved[:, 5:, 2:4] += 1.0  # the given part
    assert np.abs(np.asarray(apply(params, moved, mask, cond, spk, drop, given=given)) - z).max() > 1e-3
    np.testing.assert_array_equal(np.asarray(apply(params, tokens, mask, cond, spk, drop)),
                                  np.asarray(apply(params, tokens, mask, cond, spk, drop, given=np.zeros((2, 12, 3), bool))))


def test_part_hints_training_draws_parts_and_its_loss_falls():
    """A ``part_hints`` model trains with random proper subsets of the parts given on some windows' hidden
    tokens; its loss falls on a repeated batch."""
    import optax

    from magjax.models.configs import MTAVAEConfig, VAEConfig
    from magjax.train.configs import MMAGTrainConfig
    from magjax.train.mmag_task import MMAGTask
    from magjax.train.vae_task import MTAVAETask

    vae = MTAVAETask(MTAVAEConfig(vae=VAEConfig(width=16, layers=1, latent_dim=2), align_audio=False, align_text=False))
    cfg = MMAGConfig(token_dim=6, length=16, width=16, enc_depth=1, dec_depth=1, heads=2, buffer=2, num_speakers=2,
                     fusion=FusionConfig(width=16, low_dim=5, text=False, heads=2), diffloss=DiffLossConfig(width=16, depth=1),
                     part_hints=True)
    rng = np.random.default_rng(0)
    from magjax.core.parts import EMAGE_PARTS

    batch = {p.name: rng.normal(size=(4, 16, p.dim)).astype(np.float32) for p in EMAGE_PARTS}
    batch.update(mfcc=rng.normal(size=(4, 16, 3)).astype(np.float32), onset_amp=rng.normal(size=(4, 16, 2)).astype(np.float32),
                 speaker=np.zeros(4, np.int32))
    vae_params = jax.jit(vae.init_params)(jax.random.key(0), batch)
    task = MMAGTask(cfg, MMAGTrainConfig(part_hint_prob=0.5), vae, vae_params, latent_scale=1.0)
    given = np.asarray(task.draws_of_shape(jax.random.key(3), 400, 16)["given"])
    assert given.shape == (400, 3) and 0.35 < given.any(-1).mean() < 0.65 and not given.all(-1).any()
    params = jax.jit(task.init_params)(jax.random.key(1), batch)
    opt = optax.adam(3e-3)

    @jax.jit
    def step(params, state, key):
        loss, grads = jax.value_and_grad(lambda p: task.loss(p, task.frozen, batch, key)[0])(params)
        updates, state = opt.update(grads, state, params)
        return optax.apply_updates(params, updates), state, loss

    state, losses = opt.init(params), []
    for i in range(60):
        params, state, loss = step(params, state, jax.random.key(100 + i % 4))
        losses.append(float(loss))
    assert np.mean(losses[-8:]) < 0.8 * np.mean(losses[:8])
