"""Gesture hints (magjax.generation.hints): kept frames and parts are the hint's own poses, the motion around
them is generated from the kept frames alone (nothing of what a span held reaches it; closer to the ground
truth than free generation when in-filling, with no seam past the ground truth's 99th percentile), no hint
changes nothing, bad hints are one line."""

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


def test_fill_gaps_gives_what_the_known_frames_alone_give():
    """Known frames exactly; a gap slerped between its two known neighbours (half-way at its middle), the one
    known frame held past the ends, identity when nothing is known; nothing of the gap's own values."""
    from scipy.spatial.transform import Rotation

    from magjax.generation.hints import fill_gaps

    rng = np.random.default_rng(0)
    x = rng.normal(size=(9, 2, 3)).astype(np.float32)
    known = np.array([0, 1, 0, 0, 0, 1, 0, 1, 0], bool)
    out = fill_gaps(x, known, rotations=True)
    np.testing.assert_array_equal(out[known], x[known])
    np.testing.assert_array_equal(out[0], x[1])  # held before the first known frame
    np.testing.assert_array_equal(out[8], x[7])  # and after the last
    r1, r5 = Rotation.from_rotvec(x[1]), Rotation.from_rotvec(x[5])
    half = r1 * Rotation.from_rotvec(0.5 * (r1.inv() * r5).as_rotvec())
    assert np.allclose((half.inv() * Rotation.from_rotvec(out[3])).magnitude(), 0, atol=1e-5)  # frame 3: half-way from 1 to 5
    noisy = x.copy()
    noisy[~known] = rng.normal(size=noisy[~known].shape)
    np.testing.assert_array_equal(fill_gaps(noisy, known, rotations=True), out)
    np.testing.assert_allclose(fill_gaps(x[:, 0, :1], known)[3], (x[1, 0, :1] + x[5, 0, :1]) / 2, atol=1e-6)
    np.testing.assert_array_equal(fill_gaps(x, np.zeros(9, bool), rotations=True), 0)


def test_kept_content_depends_on_the_kept_values_alone():
    """Every part on the frames it is not kept, and what no part holds off the frames every part is kept,
    comes from the kept values: changing everything else changes nothing."""
    from magjax.core.parts import EMAGE_PARTS, PARTS
    from magjax.generation.hints import kept_content

    rng = np.random.default_rng(1)
    n = 40
    motion = (rng.normal(size=(n, 165)), rng.normal(size=(n, 3)), rng.normal(size=(n, 100)))
    kept = {"upper": np.arange(n) < 30, "hands": (np.arange(n) < 10) | (np.arange(n) >= 25), "lower": np.arange(n) % 3 == 0}
    every = kept["upper"] & kept["hands"] & kept["lower"]
    other = [x.copy() for x in motion]
    poses = other[0].reshape(n, 55, 3)
    for name, k in kept.items():
        poses[np.ix_(~k, list(PARTS[name].joints))] = rng.normal(size=(int((~k).sum()), len(PARTS[name].joints), 3))
    poses[~every, 22:25] = 0.0  # jaw and eyes: no EMAGE part
    other[1][~kept["lower"]] = 7.0
    other[2][~every] = -3.0  # no EMAGE part holds the expressions
    a = kept_content(*motion, kept, EMAGE_PARTS)
    b = kept_content(*other, kept, EMAGE_PARTS)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a[0].reshape(n, 55, 3)[every], motion[0].reshape(n, 55, 3)[every].astype(np.float32))


def test_offset_join_leaves_the_kept_pose_at_its_speed_and_reads_only_kept_frames():
    """At a seam the joined motion starts where the hint is, moving about as the hint was (not as the generated
    motion was), and is the generated motion from ``length`` frames on; in a gap
    shorter than that both sides' offsets are met at their ends; the hint's values off its kept frames are
    never read."""
    from magjax.core.parts import EMAGE_PARTS
    from magjax.generation.hints import Hint, offset_join

    rng = np.random.default_rng(3)
    n, c = 60, 3 * 2
    t = np.arange(n)[:, None]
    smooth = lambda: np.cumsum(rng.normal(scale=0.01, size=(n, 3)), 0).astype(np.float32)  # noqa: E731
    gen = tuple(np.float32(x) for x in (0.1 * rng.normal(size=(n, 165)), smooth() + 0.05 * t, np.zeros((n, 100))))
    own = tuple(np.float32(x) for x in (0.1 * rng.normal(size=(n, 165)), smooth() - 0.05 * t, np.zeros((n, 100))))
    given = np.ones((n, c), bool)
    given[10:14] = False  # a 4-frame gap (shorter than the length)
    given[30:] = False  # and one to the end
    hint = Hint(np.zeros((n, c), np.float32), given, *own, {}, specs=EMAGE_PARTS)
    _, trans, _ = offset_join(hint, gen, length=20)
    np.testing.assert_array_equal(trans[50:], gen[1][50:])  # 20 frames on: the generated motion
    seam = trans[30] - own[1][29]  # the first generated step (from the kept frame): the hint's last step, not the generated one
    own_step, gen_step = own[1][29] - own[1][28], gen[1][30] - gen[1][29]
    assert np.abs(seam - own_step).max() < 0.4 * np.abs(gen_step - own_step).min()
    _, trans, _ = offset_join(hint, gen, length=1000)  # a long length: the offset barely moves over the short gap
    both = np.linspace(0, 1, 6)[1:-1, None]  # ... and it runs from the one side's offset to the other's
    expect = gen[1][10:14] + (1 - both) * (own[1][9] - gen[1][9]) + both * (own[1][14] - gen[1][14])  # the velocities aside
    np.testing.assert_allclose(trans[10:14], expect, atol=0.05)
    scrambled = tuple(x.copy() for x in own)
    for x in scrambled:
        x[~given.all(-1)] = 5.0
    other = offset_join(Hint(hint.tokens, given, *scrambled, {}, specs=EMAGE_PARTS), gen)
    for x, y in zip(offset_join(hint, gen), other, strict=True):
        np.testing.assert_array_equal(x, y)


def test_blend_join_leaves_the_generated_frames_as_decoded_and_eases_the_kept_ones():
    """``blend``: the generated frames are the decode exactly; the kept frame next to them steps as the
    generated motion steps (not as the hint does), and kept frames ``length`` away are the hint's exactly; a
    part kept on every frame is the hint's everywhere; the hint's values off its kept frames are never read."""
    from magjax.core.parts import EMAGE_PARTS
    from magjax.generation.hints import Hint, blend_join

    rng = np.random.default_rng(4)
    n, d = 80, 2
    t = np.arange(n)[:, None]
    smooth = lambda: np.cumsum(rng.normal(scale=0.01, size=(n, 3)), 0).astype(np.float32)  # noqa: E731
    gen = tuple(np.float32(x) for x in (0.1 * rng.normal(size=(n, 165)), smooth() + 0.05 * t, np.zeros((n, 100))))
    own = tuple(np.float32(x) for x in (0.1 * rng.normal(size=(n, 165)), smooth() - 0.05 * t, np.zeros((n, 100))))
    given = np.ones((n, 3 * d), bool)
    given[30:45] = False
    hint = Hint(np.zeros((n, 3 * d), np.float32), given, *own, {}, specs=EMAGE_PARTS)
    poses, trans, _ = blend_join(hint, gen, length=20)
    np.testing.assert_array_equal(trans[30:45], gen[1][30:45])  # the decode, exactly
    np.testing.assert_array_equal(trans[:10], own[1][:10])  # 20 frames away: the hint's, exactly
    np.testing.assert_array_equal(trans[65:], own[1][65:])
    seam = trans[30] - trans[29]  # the step into the generated frames: the decode's next step, not the hint's
    own_step, gen_step = own[1][29] - own[1][28], gen[1][31] - gen[1][30]
    assert np.abs(seam - gen_step).max() < 0.4 * np.abs(gen_step - own_step).min()
    given[:, 2 * d:] = True  # lower kept on every frame: its translation is the hint's everywhere
    np.testing.assert_array_equal(blend_join(Hint(hint.tokens, given, *own, {}, specs=EMAGE_PARTS), gen, length=20)[1], own[1])
    given[:, 2 * d:] = given[:, :1]
    scrambled = tuple(x.copy() for x in own)
    for x in scrambled:
        x[30:45] = 5.0
    other = blend_join(Hint(hint.tokens, given, *scrambled, {}, specs=EMAGE_PARTS), gen, length=20)
    for x, y in zip(blend_join(hint, gen, length=20), other, strict=True):
        np.testing.assert_array_equal(x, y)


def test_temporal_hint_frames_are_the_hints_poses_and_the_rest_is_generated(take):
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
    for a, b in spans:  # every kept frame is the take's own pose (jaw and eyes too: no part holds them), exactly
        np.testing.assert_array_equal(out.poses[a:b], motion.poses[a:b])
        np.testing.assert_array_equal(out.trans[a:b], motion.trans[a:b])
    np.testing.assert_array_equal(out.betas, motion.betas)  # on the take's body
    d = gen.model.codec.context
    outside = slice(60 + d, 100 - d)
    assert np.abs(out.poses[outside] - motion.poses[outside]).max() > 1e-2  # generated, not copied
    assert np.abs(out.poses[outside] - free.poses[outside]).max() > 1e-4  # and it follows the hint around it
    # single key frames too
    keys = [30, 75, 200]
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=make_hint(gen, motion, n, frames=[(k, k + 1) for k in keys]))
    np.testing.assert_array_equal(out.poses[keys], motion.poses[keys])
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


def test_join_decode_gives_the_sampled_tokens_decode_on_kept_frames_too(take):
    """``join="decode"``: the decode of the sampled tokens everywhere; on kept frames away from the edges those
    tokens are the hint's, so the motion there is the VAE's reconstruction of the hint, not the hint."""
    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n = motion.num_frames
    hint = make_hint(gen, motion, n, frames=[(0, 150)], join="decode")
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    rec = _reconstruction(gen, hint)[0]
    inner = slice(0, 150 - gen.model.codec.context)
    np.testing.assert_allclose(out.poses[inner], rec[inner], atol=1e-4)
    assert np.abs(out.poses[inner] - motion.poses[inner]).max() > 1e-3  # the reconstruction, not the take itself


def test_a_regenerated_span_owes_nothing_to_what_it_held(take):
    """Redoing frames: the output, inside the spans and out, is the same whatever the spans held (the take's
    frames, zeros, noise) at the same seed, for every join; redoing the hands on a stretch likewise."""
    from magjax.core.conventions import HINT_JOINS
    from magjax.core.parts import PARTS
    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n = motion.num_frames
    rng = np.random.default_rng(0)

    def emptied(where, cols=slice(None), fill=np.zeros_like):
        poses, trans, ex = motion.poses.copy(), motion.trans.copy(), motion.expressions.copy()
        for a, b in where:
            poses[a:b, cols] = fill(poses[a:b, cols])
            if isinstance(cols, slice):
                trans[a:b], ex[a:b] = fill(trans[a:b]), fill(ex[a:b])
        return type(motion)(poses, trans, motion.betas, ex, motion.fps)

    def same(*motions):
        for m in motions[1:]:
            for key in ("poses", "trans", "expressions", "betas"):
                np.testing.assert_array_equal(getattr(m, key), getattr(motions[0], key), err_msg=key)

    noise = lambda x: rng.normal(size=x.shape).astype(np.float32)  # noqa: E731
    spans = [(40, 70), (150, n)]  # one between kept frames, one to the end
    takes = (motion, emptied(spans), emptied(spans, fill=noise))
    for join in HINT_JOINS:
        same(*(gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=make_hint(gen, m, n, frames=spans, keep=False, join=join))
               for m in takes))
    hands = (3 * np.asarray(PARTS["hands"].joints)[:, None] + np.arange(3)).ravel()
    takes = (motion, emptied([(60, 120)], hands), emptied([(60, 120)], hands, noise))
    same(*(gen.generate(audio, speaker=1, seed=3, sampler=FAST,
                        hint=make_hint(gen, m, n, frames=[(60, 120)], parts=("hands",), keep=False)) for m in takes))


def test_what_is_kept_reaches_a_spans_interior_through_the_sampler(take):
    """The kept frames condition the sampled tokens: with the frames around a span taken from another motion
    (the take played backwards), the span's interior, beyond the decoders' context of any kept frame, comes out
    otherwise at the same seed (``cut``: the decode as sampled). Were the known tokens not revealed to the
    sampler, only the decoders' context would carry the kept frames into the span, and the interior would not
    move at all. (How much it moves is the model's: on this 80-step run ~1e-5 rad, its tokens' ±4-frame
    attention reaching the interior only through the sampler's rounds; bench hints measures what it is worth.)"""
    import dataclasses

    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n, ctx = motion.num_frames, gen.model.codec.context
    backwards = dataclasses.replace(motion, poses=motion.poses[::-1].copy(), trans=motion.trans[::-1].copy(),
                                    expressions=motion.expressions[::-1].copy())
    a, b = 40, 40 + 2 * ctx + 12
    outs = [gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=make_hint(gen, m, n, frames=[(a, b)], keep=False, join="cut"))
            for m in (motion, backwards)]
    inner = slice(a + ctx, b - ctx)
    for spec in gen.model.codec.specs:  # the joints the model generates (those no part holds follow the kept frames)
        moved = np.abs(_joints_of(outs[0].poses[inner], spec.name) - _joints_of(outs[1].poses[inner], spec.name)).max()
        assert moved > 1e-6, (spec.name, moved)  # float32 repeats exactly; 0 when the sampler is not told


def test_in_filled_spans_beat_free_generation_and_join_without_a_pop(take, tiny_corpus):
    """On the trained tiny run, every clip's spans of 1 s and 2 s regenerated (the rest kept; nothing of a span's
    old content reaches it), three seeds: the spans' joints with the default (offset) join are closer to the
    ground truth than free generation's at the same seed; no seam moves a joint faster than the fastest frame
    step of the model's own free motion, and seams pass its 99th percentile no more often than its own frame
    steps would (each seam is the faster of two steps: 2%; 4% allowed), and the median seam, with ``offset``
    and with ``blend``, is slower than with ``cut`` (the decode as it comes, the hint's pose beside it). This 80-step model's own motion is
    faster than the ground truth's, so the model's speeds are the scale, not the ground truth's."""
    import dataclasses

    from magjax.body import default_body_model
    from magjax.body.frames import joint_positions
    from magjax.eval.hints import edges, position_error_mm, seam_dynamics, spans, speeds
    from magjax.generation.hints import join_hint, make_hint
    from magjax.readers.beat2 import Beat2Corpus

    gen = take[0]
    corpus, body = Beat2Corpus(str(tiny_corpus)), default_body_model()
    err = {k: {30: [], 60: []} for k in ("offset", "free")}
    seams, own_speed = {"offset": [], "blend": [], "cut": []}, []
    for sid in corpus.ids():
        seq = corpus.load(sid)
        n = int(len(seq.audio) / 16000 * 30)
        motion = type(seq.motion)(seq.motion.poses[:n], seq.motion.trans[:n], seq.motion.betas, seq.motion.expressions[:n], 30)
        gt = joint_positions(body, motion.poses, motion.betas)
        free = [joint_positions(body, gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, sampler=FAST).poses, motion.betas)
                for seed in range(3)]
        own_speed += [speeds(f) for f in free]
        for length in (30, 60):
            where = spans(n, length, 60)
            hint = make_hint(gen, motion, n, frames=where, keep=False)
            for seed in range(3):  # one sampling per seed: the joins differ only in what they do to its decode
                decoded = gen.generate(seq.audio, speaker=seq.speaker.index, seed=seed, sampler=FAST,
                                       hint=dataclasses.replace(hint, join="decode"))
                for join in ("offset", "blend", "cut"):
                    out = join_hint(dataclasses.replace(hint, join=join), (decoded.poses, decoded.trans, decoded.expressions))
                    got = joint_positions(body, out[0], motion.betas)
                    if join == "offset":
                        err[join][length] += [position_error_mm(got[a:b], gt[a:b])["all"] for a, b in where]
                    seams[join].extend(seam_dynamics(got, edges(hint.given.all(-1)))[0])
                err["free"][length] += [position_error_mm(free[seed][a:b], gt[a:b])["all"] for a, b in where]
    mean = {k: {length: float(np.mean(v)) for length, v in d.items()} for k, d in err.items()}
    assert all(mean["offset"][length] < mean["free"][length] for length in (30, 60)), mean
    own_speed = np.concatenate(own_speed)
    p99, fastest = np.percentile(own_speed, 99), own_speed.max()
    offset, blend, cut = (np.asarray(seams[j]) for j in ("offset", "blend", "cut"))
    assert len(offset) >= 4 * len(corpus.ids()) and offset.max() <= fastest, (offset.max(), fastest)
    assert np.mean(offset > p99) <= 0.04, (np.mean(offset > p99), p99)
    assert np.median(offset) < np.median(cut), (np.median(offset), np.median(cut))  # the offset is what joins them
    assert blend.max() <= fastest and np.median(blend) < np.median(cut), (blend.max(), np.median(blend))  # so is the blend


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
