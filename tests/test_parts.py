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


@pytest.mark.parametrize("split", sorted(SPLITS))
def test_every_split_round_trips_and_regroups_from_the_stored_parts(split):
    """split -> merge gives the body back on every joint a part holds (the rest at identity), the translation
    and contact wherever the split holds them; the EMAGE parts a cache stores regroup into the split's
    vectors exactly as splitting the body directly."""
    from magjax.body.geometry import IDENTITY_ROT6D
    from magjax.body.parts import merge_parts, split_parts

    specs = tuple(PARTS[n] for n in SPLITS[split])
    rot6d, trans, contact = _random_body(np.random.default_rng(0), (2, 5))
    parts = split_parts(rot6d, trans, contact, specs)
    assert {k: v.shape[-1] for k, v in parts.items()} == {p.name: p.dim for p in specs}
    back, t, c = merge_parts(parts, specs)
    held = sorted(j for p in specs for j in p.joints)
    assert held == sorted(set(range(55)) - {22, 23, 24})  # every named split holds the body but jaw and eyes
    np.testing.assert_array_equal(np.asarray(back)[:, :, held], rot6d[:, :, held])
    np.testing.assert_array_equal(np.asarray(back)[:, :, 22], np.broadcast_to(IDENTITY_ROT6D, (2, 5, 6)))
    np.testing.assert_array_equal(t, trans)
    np.testing.assert_array_equal(c, contact)
    stored = {k: np.asarray(v) for k, v in split_parts(rot6d, trans, contact).items()}
    for name, v in regroup(stored, EMAGE_PARTS, specs).items():
        np.testing.assert_array_equal(v, np.asarray(parts[name]))


def test_a_split_without_translation_or_contact_merges_them_as_zeros():
    from magjax.body.parts import merge_parts, split_parts

    specs = (PARTS["arms"], PARTS["hands"])
    rot6d, trans, contact = _random_body(np.random.default_rng(1), (3,))
    parts = split_parts(rot6d, trans, contact, specs)
    assert parts["arms"].shape == (3, 48)
    back, t, c = merge_parts(parts, specs)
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
    with pytest.raises(DataError, match="part 'face' needs joint 22"):
        WindowSource(cache, "train", (PartSpec("face", (22,)),))


@pytest.fixture(scope="module", params=[pytest.param("two", marks=pytest.mark.slow), "four"])
def split_run(request, tiny_cache, tmp_path_factory):
    """Tiny stage 1 + stage 2 trained on another split of the body (``parts=two|four``); the four-part stage 2
    with part hints (its transformer takes which of the four parts are given)."""
    from magjax.cli import main

    split, tmp = request.param, tmp_path_factory.mktemp(f"parts-{request.param}")
    common = ["--no-progress", "--config.train.eval_every=0", "--config.train.log_every=5", "--devices", "1"]
    assert main(["train", "vae", "--config", f"configs/mtavae_beat2.py:vae,tiny,parts={split}", "--data", str(tiny_cache),
                 "--workdir", str(tmp / "vae"), "--config.train.steps=40", "--config.optim.total_steps=40", *common]) == 0
    row = "mag,tiny,part_hints" if split == "four" else "mag,tiny"
    assert main(["train", "mmag", "--config", f"configs/mag_beat2.py:{row}", "--data", str(tiny_cache), "--vae", str(tmp / "vae"),
                 "--workdir", str(tmp / "mmag"), "--config.train.steps=30", "--config.optim.total_steps=30", *common,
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
    kept = specs[0]  # body (two) or torso (four)
    hint = make_hint(gen, motion, n, frames=[(0, 60)], parts=(kept.name,))
    hinted = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint).poses.reshape(n, 55, 3)
    np.testing.assert_array_equal(hinted[:60, list(kept.joints)], motion.poses.reshape(n, 55, 3)[:60, list(kept.joints)])
    if kept.translation:
        np.testing.assert_array_equal(gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint).trans[:60], motion.trans[:60])
    with pytest.raises(DataError, match="the model's parts are " + ", ".join(SPLITS[split])):
        make_hint(gen, motion, n, parts=("upper",))

    st = GestureStream(gen, speaker=1, sampler=FAST, seed=3)
    got = []
    for i in range(0, len(audio), 8000):
        st.push(audio[i: i + 8000])
        got.append(st.pull())
    st.finish()
    frames = Frames.concat(got + [st.pull()])
    np.testing.assert_array_equal(frames.index, np.arange(n))
    np.testing.assert_allclose(frames.poses, free.poses, rtol=0, atol=1e-4)
