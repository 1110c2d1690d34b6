"""Gesture hints (magjax.generation.hints): kept frames and parts are the hint's own poses, the motion around
them is generated (closer to the ground truth than free generation when in-filling, with no seam past the
ground truth's 99th percentile), no hint changes nothing, bad hints are one line."""

import numpy as np
import pytest
import soundfile

from magjax.core.errors import DataError
from magjax.generation.sampling import SamplerConfig

FAST = SamplerConfig(num_iter=3, diffusion_steps="5")


@pytest.fixture(scope="module")
def take(stage2, tiny_corpus):
    """(Generator, audio, ground-truth motion) of one clip of the tiny corpus."""
    from magjax.generation.generator import Generator
    from magjax.readers.beat2 import load_motion

    gen = Generator.load(str(stage2 / "mmag"))
    audio = soundfile.read(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav", dtype="float32")[0]
    motion = load_motion(tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz")
    n = int(len(audio) / 16000 * 30)
    return gen, audio, motion.__class__(motion.poses[:n], motion.trans[:n], motion.betas, motion.expressions[:n], motion.fps)


def _reconstruction(gen, hint):
    """The hint motion through the stage-1 encoders and decoders: what kept frames can come back as."""
    from magjax.generation.generator import parts_to_poses

    return parts_to_poses(gen.decode_chunked(hint.tokens), gen.model.codec.specs)


def _joints_of(poses, part):
    from magjax.core.parts import PARTS

    return np.asarray(poses).reshape(len(poses), 55, 3)[:, list(PARTS[part].joints)]


def test_temporal_hint_frames_are_the_hints_poses_and_the_rest_is_generated(take):
    from magjax.core.parts import PARTS
    from magjax.generation.hints import Hint, make_hint


    gen, audio, motion = take
    n = motion.num_frames
    free = gen.generate(audio, speaker=1, seed=3, sampler=FAST)
    # nothing given: the plain sampler's motion, exactly
    empty = Hint(np.zeros((n, gen.model.cfg.token_dim), np.float32), np.zeros((n, gen.model.cfg.token_dim), bool))
    np.testing.assert_array_equal(gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=empty).poses, free.poses)
    spans = [(20, 60), (100, n)]  # one inside the first window, one across window seams to the end
    hint = make_hint(gen, motion, n, frames=spans)
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    rec = _reconstruction(gen, hint)[0]
    body = [j for p in ("upper", "hands", "lower") for j in PARTS[p].joints]  # jaw and eyes are no part: generated
    cols = (3 * np.asarray(body)[:, None] + np.arange(3)).ravel()
    for a, b in spans:  # every kept frame is the take's own pose and translation, exactly
        np.testing.assert_array_equal(out.poses[a:b][:, cols], motion.poses[a:b][:, cols])
        np.testing.assert_array_equal(out.trans[a:b], motion.trans[a:b])
    d = gen.model.codec.context
    outside = slice(60 + d, 100 - d)
    assert np.abs(out.poses[outside] - motion.poses[outside]).max() > 1e-2  # generated, not copied
    assert np.abs(out.poses[outside] - free.poses[outside]).max() > 1e-4  # and it follows the hint around it
    # single key frames too
    keys = [30, 75, 200]
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=make_hint(gen, motion, n, frames=[(k, k + 1) for k in keys]))
    np.testing.assert_array_equal(out.poses[keys][:, cols], motion.poses[keys][:, cols])
    assert np.abs(out.poses[keys[0] + d + 1: keys[1] - d - 1] - rec[keys[0] + d + 1: keys[1] - d - 1]).max() > 1e-2


def test_part_hint_keeps_the_hands_and_regenerates_the_rest(take):
    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n = motion.num_frames
    hint = make_hint(gen, motion, n, parts=("hands",))
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    np.testing.assert_array_equal(_joints_of(out.poses, "hands"), _joints_of(motion.poses, "hands"))
    assert np.abs(_joints_of(out.poses, "upper") - _joints_of(motion.poses, "upper")).max() > 1e-2  # the body is generated
    redo = make_hint(gen, motion, n, parts=("hands",), keep=False)  # its complement: redo the hands
    assert (redo.given == ~hint.given).all()


def test_kept_hands_are_the_takes_even_where_the_vae_cannot_reproduce_them(take):
    """A take unlike the training data (the hands shaking 0.3 rad at 10 Hz): its VAE reconstruction is far
    from it, and the kept hands are still the take's, exactly."""
    from magjax.core.parts import PARTS
    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n = motion.num_frames
    poses = motion.poses.copy().reshape(n, 55, 3)
    shake = 0.3 * np.sin(2 * np.pi * 10 * np.arange(n) / 30)[:, None, None] * np.random.default_rng(0).standard_normal((1, 30, 3))
    poses[:, list(PARTS["hands"].joints)] += shake.astype(np.float32)
    shaky = type(motion)(poses.reshape(n, 165), motion.trans, motion.betas, motion.expressions, motion.fps)
    hint = make_hint(gen, shaky, n, parts=("hands",))
    rec = _reconstruction(gen, hint)[0]
    assert np.abs(_joints_of(rec, "hands") - _joints_of(shaky.poses, "hands")).mean() > 0.05  # the VAE does not give it back
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    np.testing.assert_array_equal(_joints_of(out.poses, "hands"), _joints_of(shaky.poses, "hands"))


def test_without_the_crossfade_the_kept_frames_are_the_sampled_tokens_decode(take):
    """``crossfade=False``: the decode of the sampled tokens everywhere; on kept frames away from the edges those
    tokens are the hint's, so the motion there is the VAE's reconstruction of the hint, not the hint."""
    from magjax.generation.hints import make_hint


    gen, audio, motion = take
    n = motion.num_frames
    hint = make_hint(gen, motion, n, frames=[(0, 150)], crossfade=False)
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    rec = _reconstruction(gen, hint)[0]
    inner = slice(0, 150 - gen.model.codec.context)
    np.testing.assert_allclose(out.poses[inner], rec[inner], atol=1e-4)
    assert np.abs(out.poses[inner] - motion.poses[inner]).max() > 1e-3  # the reconstruction, not the take itself


@pytest.mark.parametrize("length", [15, 60])
def test_in_filled_spans_beat_free_generation_and_join_without_a_pop(take, stage2, tiny_corpus, length):
    """On the trained tiny run, every clip's spans of 0.5 s and 2 s regenerated (the rest kept), three seeds:
    the spans' joints are closer to the ground truth than free generation's at the same seed; no hint edge
    moves a joint faster than the ground truth's fastest frame step, and edges pass the ground truth's 99th
    percentile of speed no more often than the ground truth's own frame steps would (each edge is the faster
    of two steps: 2% for the ground truth; 4% allowed). A hard cut at the edges, or a cross-fade that is not
    geodesic, fails both."""
    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.eval.hints import edges, position_error_mm, seam_dynamics, spans, speeds
    from magjax.generation.hints import make_hint
    from magjax.readers.beat2 import Beat2Corpus

    gen = take[0]
    corpus, body = Beat2Corpus(str(tiny_corpus)), default_body_model()
    gen_err, free_err, seams, gt_speed = [], [], [], []
    for sid in corpus.ids():
        seq = corpus.load(sid)
        n = int(len(seq.audio) / 16000 * 30)
        motion = type(seq.motion)(seq.motion.poses[:n], seq.motion.trans[:n], seq.motion.betas, seq.motion.expressions[:n], 30)
        gt = joint_positions(body, motion.poses, motion.betas)
        gt_speed.append(speeds(gt))
        where = spans(n, length, 60)
        hint = make_hint(gen, motion, n, frames=where, keep=False)
        for seed in range(3):
            got = joint_positions(body, gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, sampler=FAST, hint=hint).poses,
                                  motion.betas)
            free = joint_positions(body, gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, sampler=FAST).poses, motion.betas)
            gen_err += [position_error_mm(got[a:b], gt[a:b])["all"] for a, b in where]
            free_err += [position_error_mm(free[a:b], gt[a:b])["all"] for a, b in where]
            seams.extend(seam_dynamics(got, edges(hint.given.all(-1)))[0])
    gt_speed = np.concatenate(gt_speed)
    p99, fastest = np.percentile(gt_speed, 99), gt_speed.max()
    assert np.mean(gen_err) < np.mean(free_err), (np.mean(gen_err), np.mean(free_err))
    seams = np.asarray(seams)
    assert len(seams) >= 2 * len(corpus.ids()) and seams.max() <= fastest, (seams.max(), fastest)
    assert np.mean(seams > p99) <= 0.04, (np.mean(seams > p99), p99)


def test_bad_hints_are_named(take):
    from magjax.generation.hints import make_hint, parse_frames, parse_parts

    gen, audio, motion = take
    n = motion.num_frames
    with pytest.raises(DataError, match="frames, but the audio gives"):
        make_hint(gen, motion, n + 5)
    with pytest.raises(DataError, match="outside the motion's frames"):
        parse_frames(f"10:{n + 1}", n)
    with pytest.raises(DataError, match="give frame ranges as A:B"):
        parse_frames("10-20", n)
    with pytest.raises(DataError, match="outside"):
        parse_frames("30:10", n)
    assert parse_frames("0:90,300:", 400) == [(0, 90), (300, 400)]
    with pytest.raises(DataError, match="the hint's parts 'hands,feet': unknown part 'feet'; the model's parts are upper, hands, lower"):
        make_hint(gen, motion, n, parts=parse_parts("hands,feet"))
    with pytest.raises(DataError, match="--pick ' ,': no part named"):
        parse_parts(" ,", "--pick")
    with pytest.raises(DataError, match="keep nothing"):
        make_hint(gen, motion, n, keep=False)
    # the library names its fields; the CLI gives its flags as the labels (tests/test_bad_inputs.py)
    from magjax.generation.hints import HintSpec

    with pytest.raises(DataError, match=r"^hint.frames/hint.parts/hint.regenerate_frames/hint.regenerate_parts need hint.motion"):
        HintSpec(parts="hands").resolve(n)
    with pytest.raises(DataError, match="^--pick 3:2 is outside"):
        parse_frames("3:2", n, "--pick")


def test_generate_cli_keeps_the_hinted_hands_on_a_stretch(take, stage2, tiny_corpus, tmp_path, capsys):
    """``magjax generate --hint TAKE --hint-parts hands --hint-frames A:B``: the hands of those frames are the
    take's, exactly, and ``--regenerate-frames`` is the complement of ``--hint-frames``."""
    from magjax.cli import main
    from magjax.core.parts import PARTS
    from magjax.generation.hints import HintSpec
    from magjax.readers.beat2 import load_motion

    gen, _, motion = take
    n = motion.num_frames
    src = tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"
    out = tmp_path / "kept.npz"
    args = ["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav"),
            "--num-iter", "3", "--steps", "5", "--no-progress", "--hint", str(src)]
    assert main(args + ["--hint-parts", "hands", "--hint-frames", "0:120", "--out", str(out)]) == 0
    got = load_motion(out).poses.reshape(n, 55, 3)[:, list(PARTS["hands"].joints)]
    np.testing.assert_array_equal(got[:120], motion.poses.reshape(n, 55, 3)[:120, list(PARTS["hands"].joints)])
    assert np.abs(got[120 + gen.model.codec.context:] - motion.poses.reshape(n, 55, 3)[120 + gen.model.codec.context:,
                                                                                       list(PARTS["hands"].joints)]).max() > 1e-2
    keep = HintSpec(str(src), frames="0:120").resolve(n)
    redo = HintSpec(str(src), regenerate_frames="0:120").resolve(n)
    assert keep[1] == redo[1] == [(0, 120)] and keep[3] and not redo[3]


def test_window_context_counts_the_kept_frames_a_spans_window_holds():
    from magjax.eval.hints import window_context

    kept = np.ones(300, bool)
    kept[100:115] = False  # generated by window 1 (frames 60 .. 123, new from 64): 40 kept before, 9 after
    assert window_context(kept, 100, 115, 64, 4) == (40.0, 9.0)
    kept = np.ones(300, bool)
    kept[120:180] = False  # frames 120-123 in window 1 (60 .. 123), 124-179 in window 2 (120 .. 183)
    left, right = window_context(kept, 120, 180, 64, 4)
    assert left == (4 * 60 + 56 * 0) / 60 and right == (4 * 0 + 56 * 4) / 60
