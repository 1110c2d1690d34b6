"""Body parts as data (magjax.core.parts): splits other than EMAGE's, end to end with no code change."""

import dataclasses

import numpy as np
import pytest
import soundfile

from magjax.core.parts import EMAGE_PARTS, PARTS, SPLITS, PartSpec, check_split, gather_index, regroup
from magjax.generation.sampling import SamplerConfig

FAST = SamplerConfig(num_iter=3, diffusion_steps="5")


def _random_body(rng, lead):
    from magjax.body.geometry import axis_angle_to_rot6d

    rot6d = np.asarray(axis_angle_to_rot6d(rng.normal(size=lead + (55, 3)).astype(np.float32)))
    return rot6d, rng.normal(size=lead + (3,)).astype(np.float32), (rng.uniform(size=lead + (4,)) > 0.5).astype(np.float32)


def _face_cache(corpus, out):
    """The tiny corpus prepared with the face (jaw and expression coefficients) beside the body."""
    from magjax.commands.demo import QUICK_PREPARE
    from magjax.data.prepare import prepare
    from magjax.readers.configs import Beat2DataConfig

    prepare(Beat2DataConfig(root=str(corpus)), dataclasses.replace(QUICK_PREPARE, features=QUICK_PREPARE.features + ("face",)),
            str(out), progress=False)
    return out


@pytest.mark.parametrize("split", sorted(SPLITS))
def test_every_split_round_trips_and_regroups_from_the_stored_parts(split):
    """split -> merge gives the body back on every joint a part holds (the rest at identity), the translation,
    contact and expression coefficients wherever the split holds them (zero elsewhere); the parts a cache
    stores (EMAGE's, and the face) regroup into the split's vectors exactly as splitting the body directly."""
    from magjax.body.geometry import IDENTITY_ROT6D
    from magjax.body.parts import merge_parts, split_parts

    specs = tuple(PARTS[n] for n in SPLITS[split])
    rng = np.random.default_rng(0)
    rot6d, trans, contact = _random_body(rng, (2, 5))
    expressions = rng.normal(size=(2, 5, 100)).astype(np.float32)
    parts = split_parts(rot6d, trans, contact, specs, expressions)
    assert {k: v.shape[-1] for k, v in parts.items()} == {p.name: p.dim for p in specs}
    back, t, c, e = merge_parts(parts, specs)
    face = "face" in SPLITS[split]
    held = sorted(j for p in specs for j in p.joints)
    assert held == sorted(set(range(55)) - {23, 24} - ({22} if not face else set()))  # the body, the jaw with the face
    np.testing.assert_array_equal(np.asarray(back)[:, :, held], rot6d[:, :, held])
    np.testing.assert_array_equal(np.asarray(back)[:, :, 23], np.broadcast_to(IDENTITY_ROT6D, (2, 5, 6)))
    np.testing.assert_array_equal(t, trans)
    np.testing.assert_array_equal(c, contact)
    np.testing.assert_array_equal(e, expressions if face else 0)
    have = EMAGE_PARTS + (PARTS["face"],)
    stored = {k: np.asarray(v) for k, v in split_parts(rot6d, trans, contact, have, expressions).items()}
    for name, v in regroup(stored, have, specs).items():
        np.testing.assert_array_equal(v, np.asarray(parts[name]))


def test_the_part_holding_the_translation_or_the_expressions_carries_them_through_a_hint():
    """offset_join / keep_exactly move the translation and the expression coefficients with the part that holds
    them (the body of the two-part split, a face), not with a part of a fixed name; what no part holds (the
    eyes, the coefficients past the face's) is the hint's."""
    from scipy.spatial.transform import Rotation

    from magjax.generation.hints import Hint, keep_exactly, offset_join

    rng = np.random.default_rng(2)
    n, specs = 6, tuple(PARTS[p] for p in SPLITS["two"]) + (PartSpec("mouth", (22,), expressions=10),)
    generated = (rng.normal(size=(n, 165)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
                 rng.normal(size=(n, 100)).astype(np.float32))
    own = tuple(rng.normal(size=x.shape).astype(np.float32) for x in generated)
    given = np.zeros((n, 3 * 4), bool)  # three parts of 4 channels
    given[:3, 8:] = True  # the mouth (the third part: channels 8-11) on frames 0-2
    given[:2, :4] = True  # the body on frames 0-1
    hint = Hint(np.zeros((n, 12), np.float32), given, own[0], own[1], own[2], {}, specs=specs)
    poses, trans, expressions = keep_exactly(hint, generated)
    np.testing.assert_array_equal(expressions[:3, :10], own[2][:3, :10])
    np.testing.assert_array_equal(expressions[3:, :10], generated[2][3:, :10])
    np.testing.assert_array_equal(expressions[:, 10:], own[2][:, 10:])  # no part holds them
    np.testing.assert_array_equal(poses[:3, 66:69], own[0][:3, 66:69])  # the jaw
    np.testing.assert_array_equal(poses[3:, 66:69], generated[0][3:, 66:69])
    np.testing.assert_array_equal(poses[:, 69:75], own[0][:, 69:75])  # the eyes: no part
    np.testing.assert_array_equal(trans[:2], own[1][:2])
    np.testing.assert_array_equal(trans[2:], generated[1][2:])  # the body is not kept there
    # the offset over 3 frames: frame 2 leaves frame 1 where the hint is and as fast as it was moving; frame 5 is too far
    poses, trans, expressions = offset_join(hint, generated, length=3)
    u = 1 / 3
    w0, w1 = 2 * u ** 3 - 3 * u ** 2 + 1, 3 * (u ** 3 - 2 * u ** 2 + u)
    g, h = generated[1], own[1]
    np.testing.assert_allclose(trans[2], g[2] + w0 * (h[1] - g[1]) + w1 * ((h[1] - h[0]) - (g[2] - g[1])), atol=1e-5)
    np.testing.assert_array_equal(trans[5], generated[1][5])
    np.testing.assert_array_equal(trans[:2], generated[1][:2])  # kept frames are keep_exactly's
    g, h = generated[2][:, :10], own[2][:, :10]
    np.testing.assert_allclose(expressions[3, :10], g[3] + w0 * (h[2] - g[2]) + w1 * ((h[2] - h[1]) - (g[3] - g[2])), atol=1e-5)
    np.testing.assert_array_equal(expressions[:, 10:], generated[2][:, 10:])
    g, h = (Rotation.from_rotvec(x[:, 3:6]) for x in (generated[0], own[0]))  # joint 1, the body's
    step = w0 * (g[1].inv() * h[1]).as_rotvec() + w1 * ((h[0].inv() * h[1]).as_rotvec() - (g[1].inv() * g[2]).as_rotvec())
    np.testing.assert_allclose(poses[2, 3:6], (g[2] * Rotation.from_rotvec(step)).as_rotvec(), atol=1e-5)


def test_a_split_without_translation_or_contact_merges_them_as_zeros():
    from magjax.body.parts import merge_parts, split_parts

    specs = (PARTS["arms"], PARTS["hands"])
    rot6d, trans, contact = _random_body(np.random.default_rng(1), (3,))
    parts = split_parts(rot6d, trans, contact, specs)
    assert parts["arms"].shape == (3, 48)
    back, t, c, _ = merge_parts(parts, specs)
    np.testing.assert_array_equal(np.asarray(back)[:, 13], rot6d[:, 13])
    np.testing.assert_array_equal(t, 0)
    np.testing.assert_array_equal(c, 0)


def test_bad_parts_and_splits_say_what_is_wrong():
    with pytest.raises(ValueError, match="distinct SMPL-X joints"):
        PartSpec("tail", (3, 55))
    with pytest.raises(ValueError, match="no joints"):
        PartSpec("nothing", ())
    with pytest.raises(ValueError, match="joint 3 is in both part 'upper' and part 'torso'"):
        check_split((PARTS["upper"], PARTS["torso"]))
    with pytest.raises(ValueError, match="hold the translation"):
        check_split((PARTS["lower"], dataclasses.replace(PARTS["upper"], translation=True)))
    with pytest.raises(ValueError, match="part 'face' needs joint 22"):
        gather_index(EMAGE_PARTS, PartSpec("face", (22,)))
    with pytest.raises(ValueError, match="part 'face' needs the expressions"):
        gather_index(EMAGE_PARTS + (PartSpec("jaw", (22,)),), PARTS["face"])
    with pytest.raises(ValueError, match="expressions must be 0-100"):
        PartSpec("face", (22,), expressions=101)
    with pytest.raises(ValueError, match="hold the expressions"):
        check_split((PARTS["face"], PartSpec("brows", (15,), expressions=4)))


def test_the_vae_config_names_its_parts_defines_new_ones_and_checks_them():
    from magjax.core.config import from_dataclass, to_dataclass
    from magjax.core.errors import ConfigError
    from magjax.models.configs import MTAVAEConfig, VAEConfig

    own = PartSpec("left_arm", (13, 16, 18, 20))
    cfg = MTAVAEConfig(parts=("left_arm", "hands"), extra_parts=(own,),
                       part_vae=(VAEConfig(width=32, layers=1, latent_dim=8), VAEConfig(width=64, layers=3, latent_dim=8)),
                       vae=VAEConfig(latent_dim=8))
    assert cfg.specs == (own, PARTS["hands"]) and cfg.vae_of("hands").layers == 3
    back = to_dataclass(MTAVAEConfig, from_dataclass(cfg))  # what a run's checkpoint records and loads
    assert back == cfg and isinstance(back.extra_parts[0], PartSpec) and isinstance(back.part_vae[0], VAEConfig)
    for bad, match in [(dict(parts=("upper", "wings")), "unknown part 'wings'"),
                       (dict(parts=("upper", "torso")), "joint 3 is in both"),
                       (dict(parts=("upper", "hands"), part_vae=(VAEConfig(),)), "part_vae has 1 entries for the 2 parts"),
                       (dict(parts=("upper", "hands"), part_vae=(VAEConfig(), VAEConfig(latent_dim=8))), "latent_dim|code_dim")]:
        with pytest.raises(ConfigError, match=match):
            to_dataclass(MTAVAEConfig, from_dataclass(MTAVAEConfig()).to_dict() | {k: v for k, v in bad.items()})


def test_the_loader_reads_any_split_from_a_cache_of_emage_parts(tiny_cache):
    from magjax.core.errors import DataError
    from magjax.data.cache import FeatureCache
    from magjax.data.loader import WindowSource, sequences

    cache = FeatureCache(tiny_cache)
    assert cache.stored_parts() == EMAGE_PARTS
    four = tuple(PARTS[n] for n in SPLITS["four"])
    rows = np.arange(5)
    got = WindowSource(cache, "train", four + ("mfcc",)).read(rows)
    stored = WindowSource(cache, "train", EMAGE_PARTS).read(rows)
    assert sorted(got) == sorted(["torso", "arms", "hands", "lower", "mfcc", "speaker"])
    for name, v in regroup(stored, EMAGE_PARTS, four).items():
        np.testing.assert_array_equal(got[name], v)
    assert got["torso"].shape == (5, cache.window, 30)
    _, whole = next(sequences(cache, "test", (PARTS["body"],)))
    _, emage = next(sequences(cache, "test", EMAGE_PARTS))
    np.testing.assert_array_equal(whole["body"], regroup(emage, EMAGE_PARTS, (PARTS["body"],))["body"])
    with pytest.raises(DataError, match="part 'face' needs joint 22.*--features face"):
        WindowSource(cache, "train", (PARTS["face"],))


def test_prepare_stores_the_face_and_the_loader_reads_it(tiny_corpus, tmp_path):
    """``--features face``: the jaw's rot6d and the take's expression coefficients, as the BEAT2 file holds them."""
    from magjax.body.geometry import axis_angle_to_rot6d
    from magjax.data.cache import FeatureCache
    from magjax.data.loader import sequences
    from magjax.readers.beat2 import load_motion

    cache = FeatureCache(_face_cache(tiny_corpus, tmp_path / "cache"))
    assert cache.stored_parts() == EMAGE_PARTS + (PARTS["face"],)
    info, got = next(sequences(cache, "test", (PARTS["face"], PartSpec("jaw_and_head", (15, 22)))))
    motion = load_motion(tiny_corpus / "smplxflame_30" / f"{info['id']}.npz")
    n = info["frames"]
    np.testing.assert_allclose(got["face"][0, :, :6], np.asarray(axis_angle_to_rot6d(motion.poses[:n].reshape(n, 55, 3)[:, 22])), atol=1e-6)
    np.testing.assert_array_equal(got["face"][0, :, 6:], motion.expressions[:n])
    assert np.abs(motion.expressions[:n, :10]).max() > 0.01  # the synthetic face moves
    assert got["jaw_and_head"].shape == (1, n, 12)


# trained runs: slow, as every test of a trained model (the two-part split is held by the unit tests above: its
# translation and regrouping; a third trained split repeated these checks, and four's lower body keeps the
# translation through a hint here)
@pytest.fixture(scope="module", params=[pytest.param("four", marks=pytest.mark.slow), pytest.param("emage_face", marks=pytest.mark.slow)])
def split_run(request, tiny_cache, tiny_corpus, tmp_path_factory):
    """Tiny stage 1 + stage 2 trained on another split of the body (``parts=four|emage_face``); the four-part
    stage 2 with part hints (its transformer takes which of the four parts are given); the face from a cache
    prepared with it."""
    from magjax.cli import main

    split, tmp = request.param, tmp_path_factory.mktemp(f"parts-{request.param}")
    if split == "emage_face":
        tiny_cache = _face_cache(tiny_corpus, tmp / "cache")
    common = ["--no-progress", "--config.train.eval_every=0", "--config.train.log_every=5", "--devices", "1"]
    assert main(["train", "vae", "--config", f"configs/mtavae_beat2.py:vae,tiny,parts={split}", "--data", str(tiny_cache),
                 "--workdir", str(tmp / "vae"), "--config.train.steps=40", "--config.optim.total_steps=40", *common]) == 0
    row = {"four": "mag,tiny,part_hints", "emage_face": "mag,tiny,face"}.get(split, "mag,tiny")
    wide = ["--config.model.diffloss.width=128"] if split == "four" else []  # four parts' 64 channels need a head wider than 64
    assert main(["train", "mmag", "--config", f"configs/mag_beat2.py:{row}", "--data", str(tiny_cache), "--vae", str(tmp / "vae"),
                 "--workdir", str(tmp / "mmag"), "--config.train.steps=30", "--config.optim.total_steps=30", *common, *wide,
                 "--config.use_hubert=False"]) == 0
    return split, tmp


def test_a_model_of_another_split_trains_generates_streams_and_keeps_a_hinted_part(split_run, tiny_corpus):
    """No code names the parts: stage 1's loss falls on the split, the generator loads its parts from the run,
    a hint keeps one of them exactly on the frames it gives, the live stream gives the offline motion, and a
    part the model does not have is refused naming the model's parts."""
    from magjax.core.errors import DataError
    from magjax.generation.generator import Generator
    from magjax.generation.hints import make_hint
    from magjax.generation.stream import Frames, GestureStream
    from magjax.readers.beat2 import load_motion
    from magjax.train.metrics import read_metrics

    split, run = split_run
    rows = read_metrics(str(run / "vae" / "metrics.jsonl"))
    assert np.mean([r["loss"] for r in rows[-2:]]) < 0.8 * rows[0]["loss"]
    gen = Generator.load(str(run / "mmag"))
    specs = gen.model.codec.specs
    assert gen.model.codec.parts == SPLITS[split] and gen.model.cfg.token_dim == len(specs) * gen.model.codec.code_dim
    audio = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")[0][: 16000 * 4]
    motion = load_motion(tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz")
    n = len(audio) * 30 // 16000
    motion = dataclasses.replace(motion, poses=motion.poses[:n], trans=motion.trans[:n], expressions=motion.expressions[:n])

    free = gen.generate(audio, speaker=1, seed=3, sampler=FAST)
    assert free.poses.shape == (n, 165) and np.isfinite(free.poses).all()
    kept = specs[-1]  # the face (emage_face), or the lower body with the translation (four)
    hint = make_hint(gen, motion, n, frames=[(0, 60)], parts=(kept.name,))
    hinted = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    joints = list(kept.joints)
    np.testing.assert_array_equal(hinted.poses.reshape(n, 55, 3)[:60, joints], motion.poses.reshape(n, 55, 3)[:60, joints])
    if kept.translation:
        np.testing.assert_array_equal(hinted.trans[:60], motion.trans[:60])
    if kept.expressions:  # the face: its coefficients kept where given, generated (and moving) elsewhere
        np.testing.assert_array_equal(hinted.expressions[:60], motion.expressions[:60])
        assert np.abs(free.expressions).max() > 0 and np.abs(hinted.expressions[90:] - motion.expressions[90:]).max() > 1e-3
        # keep the body and regenerate the face: the body's joints and translation exact, the face generated
        body = make_hint(gen, motion, n, parts=("upper", "hands", "lower"))
        redone = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=body)
        not_face = [j for j in range(55) if j not in (22, 23, 24)]
        np.testing.assert_array_equal(redone.poses.reshape(n, 55, 3)[:, not_face], motion.poses.reshape(n, 55, 3)[:, not_face])
        np.testing.assert_array_equal(redone.trans, motion.trans)
        assert np.abs(redone.expressions - motion.expressions).max() > 1e-3 and np.abs(redone.expressions).max() > 0
        # keep the face (and the rest of the body) and regenerate the hands
        face_kept = make_hint(gen, motion, n, parts=("upper", "lower", "face"))
        redone = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=face_kept)
        np.testing.assert_array_equal(redone.expressions, motion.expressions)
        np.testing.assert_array_equal(redone.poses[:, 66:69], motion.poses[:, 66:69])
        hands = list(range(25, 55))
        assert np.abs(redone.poses.reshape(n, 55, 3)[:, hands] - motion.poses.reshape(n, 55, 3)[:, hands]).max() > 1e-3
    else:
        np.testing.assert_array_equal(free.expressions, 0)
    with pytest.raises(DataError, match="the model's parts are " + ", ".join(SPLITS[split])):
        make_hint(gen, motion, n, parts=("wings",))

    st = GestureStream(gen, speaker=1, sampler=FAST, seed=3, live=None)  # the offline grid: offline's motion
    got = []
    for i in range(0, len(audio), 8000):
        st.push(audio[i: i + 8000])
        got.append(st.pull())
    st.finish()
    frames = Frames.concat(got + [st.pull()])
    np.testing.assert_array_equal(frames.index, np.arange(n))
    np.testing.assert_allclose(frames.poses, free.poses, rtol=0, atol=1e-4)
    np.testing.assert_allclose(frames.expressions, free.expressions, rtol=0, atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("split_run", ["emage_face"], indirect=True)
def test_evaluate_scores_the_face_as_emage_does(split_run, tiny_corpus, smplx_model_file, tmp_path, capsys):
    """A model with a face gets EMAGE's face columns: vertex MSE and LVD with --smplx-model, the coefficient-space
    errors and lip sync always. The ground truth's errors are 0 and its lip sync high; a method row whose motion
    is the ground truth with every coefficient moved by 0.1 and the jaw turned has exactly the errors that
    perturbation gives; the table prints EMAGE's scales."""
    import json

    from magjax.cli import main
    from magjax.eval.evaluate import evaluate
    from magjax.eval.face import FaceMesh, lip_sync, mse_lvd
    from magjax.readers.beat2 import Beat2Corpus, Motion

    _, run = split_run
    cache = run / "cache"
    assert main(["train", "evaluator", "--config", "configs/fgd_evaluator.py:tiny,steps=30", "--data", str(cache),
                 "--workdir", str(run / "ev"), "--no-progress", "--config.train.eval_every=0", "--devices", "1"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", str(run / "mmag"), "--data", str(cache), "--evaluator", str(run / "ev"), "--controls",
                 "--num-iter", "2", "--steps", "3", "--smplx-model", str(smplx_model_file), "--out", str(tmp_path / "e"),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| face MSE x1e8 (lower) | LVD x1e5 (lower) | face MSE, coefficients (lower) | LVD, coefficients (lower) | lip-sync r" in out
    report = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert report["face"]["space"] == "vertices"
    rows = {r["name"]: r for r in report["rows"]}
    gt = rows["ground truth"]
    assert gt["face_coef_mse"] == gt["face_coef_lvd"] == gt["face_vertex_mse"] == gt["face_vertex_lvd"] == 0.0 and gt["lip_sync_r"] > 0.6
    for name, row in rows.items():
        assert np.isfinite([row["face_coef_mse"], row["face_coef_lvd"], row["face_vertex_mse"], row["face_vertex_lvd"]]).all(), name

    corpus = Beat2Corpus(tiny_corpus)
    test = [corpus.load(i) for i in report["sequences"]]

    def perturbed(seq, n):
        poses = seq.motion.poses[:n].copy()
        poses[:, 66] += 0.05 * np.sin(np.arange(n) / 5)  # the jaw turned, differently each frame
        return Motion.from_poses(poses, seq.motion.trans[:n], seq.motion.expressions[:n] + 0.1)

    def generate(gen, requests, sampler):
        assert len(requests) == len(test)
        return [perturbed(s, r.n_frames) for s, r in zip(test, requests, strict=True)]

    got = evaluate(str(run / "mmag"), str(cache), evaluator=str(run / "ev"), generate=generate, smplx_model=str(smplx_model_file))
    method = got["rows"][0]
    mesh = FaceMesh(str(smplx_model_file))
    coef, vert, sync, total = np.zeros(2), np.zeros(2), [], 0
    for s, n in zip(test, got["frames"], strict=True):
        m = perturbed(s, n)
        g = s.motion
        p_face = np.concatenate([m.poses[:, 66:69], m.expressions], 1)
        g_face = np.concatenate([g.poses[:n, 66:69], g.expressions[:n]], 1)
        coef += n * np.asarray(mse_lvd(p_face, g_face))
        vert += n * np.asarray(mse_lvd(mesh.vertices(m.poses, m.expressions, g.betas),
                                       mesh.vertices(g.poses[:n], g.expressions[:n], g.betas)))
        sync.append(lip_sync(m.poses, s.audio))
        total += n
    np.testing.assert_allclose([method["face_coef_mse"], method["face_coef_lvd"]], coef / total, rtol=1e-9)
    np.testing.assert_allclose([method["face_vertex_mse"], method["face_vertex_lvd"]], vert / total, rtol=1e-6)
    assert method["lip_sync_r"] == pytest.approx(np.mean(sync))
    assert method["face_coef_mse"] > (100 * 0.01) / 103  # the coefficients' part of it, and the jaw's on top

    # scripts/bench/face.py's quality rows on the same run (one seed): every row, the VAE's floor, mean and SE
    from scripts_in_process import run_script

    res = run_script("bench", ["face", "--run", run / "mmag", "--cache", cache, "--evaluator", run / "ev", "--seeds", "1",
                               "--preset", "live", "--json", tmp_path / "q.json"])
    assert res.returncode == 0, res.stderr[-2000:]
    rows = {r["row"]: r for r in json.loads((tmp_path / "q.json").read_text())["quality"]}
    assert len(rows) == 6 and rows["ground truth"]["face_coef_mse"] == 0 and rows["ground truth"]["lip_sync_r"] > 0.6
    assert rows["stage 1 reconstruction (the VAE's "
                "floor)"]["pairs"] == len(test) and all(np.isfinite(r["lip_sync_r_se"]) for r in rows.values())
