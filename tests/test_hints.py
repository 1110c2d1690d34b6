"""Gesture hints (magjax.generation.hints): kept frames and parts come back as the hint's own reconstruction,
no hint changes nothing, bad hints are one line."""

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

    return parts_to_poses(gen.decode_chunked(hint.tokens))


def test_temporal_hint_frames_come_back_and_the_rest_is_generated(take):
    from magjax.generation.hints import Hint, make_hint
    from magjax.generation.stream import decoder_context

    gen, audio, motion = take
    n = motion.num_frames
    free = gen.generate(audio, speaker=1, seed=3, sampler=FAST)
    # nothing given: the plain sampler's motion, exactly
    empty = Hint(np.zeros((n, gen.task.cfg.token_dim), np.float32), np.zeros((n, gen.task.cfg.token_dim), bool))
    np.testing.assert_array_equal(gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=empty).poses, free.poses)
    spans = [(20, 60), (100, n)]  # one inside the first window, one across window seams to the end
    hint = make_hint(gen, motion, n, frames=spans)
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    rec, _ = _reconstruction(gen, hint)
    d = decoder_context(gen)
    for a, b in spans:  # every kept frame is the reconstruction, up to the spans' edges
        np.testing.assert_allclose(out.poses[a:b], rec[a:b], atol=1e-4)
    outside = slice(60 + d, 100 - d)
    assert np.abs(out.poses[outside] - rec[outside]).max() > 1e-2  # generated, not copied
    assert np.abs(out.poses[outside] - free.poses[outside]).max() > 1e-4  # and it follows the hint around it
    # single key frames too (their decode reads generated tokens on either side: the hint's decode is blended in)
    keys = [30, 75, 200]
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=make_hint(gen, motion, n, frames=[(k, k + 1) for k in keys]))
    np.testing.assert_allclose(out.poses[keys], rec[keys], atol=1e-4)
    assert np.abs(out.poses[keys[0] + d + 1: keys[1] - d - 1] - rec[keys[0] + d + 1: keys[1] - d - 1]).max() > 1e-2


def test_part_hint_keeps_the_hands_and_regenerates_the_rest(take):
    from magjax.body.parts import PART_JOINTS
    from magjax.generation.hints import make_hint

    gen, audio, motion = take
    n = motion.num_frames
    hint = make_hint(gen, motion, n, parts=("hands",))
    out = gen.generate(audio, speaker=1, seed=3, sampler=FAST, hint=hint)
    rec, _ = _reconstruction(gen, hint)
    joints = lambda poses, part: poses.reshape(n, 55, 3)[:, list(PART_JOINTS[part])]
    np.testing.assert_allclose(joints(out.poses, "hands"), joints(rec, "hands"), atol=1e-4)  # each part decodes its own latents
    assert np.abs(joints(out.poses, "upper") - joints(rec, "upper")).max() > 1e-2  # the body is generated
    redo = make_hint(gen, motion, n, parts=("hands",), keep=False)  # its complement: redo the hands
    assert (redo.given == ~hint.given).all()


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
    with pytest.raises(DataError, match="unknown part feet; the parts are upper, hands, lower"):
        parse_parts("hands,feet")
    with pytest.raises(DataError, match="keep nothing"):
        make_hint(gen, motion, n, keep=False)


def test_generate_cli_keeps_the_hinted_hands_on_a_stretch(take, stage2, tiny_corpus, tmp_path, capsys):
    """``magjax generate --hint TAKE --hint-parts hands --hint-frames A:B``: the hands of those frames are the
    take's (its reconstruction), and ``--regenerate-frames`` is the complement of ``--hint-frames``."""
    from magjax.body.parts import PART_JOINTS
    from magjax.cli import main
    from magjax.generation.hints import HintSpec, make_hint
    from magjax.generation.stream import decoder_context
    from magjax.readers.beat2 import load_motion

    gen, _, motion = take
    n = motion.num_frames
    src = tiny_corpus / "smplxflame_30" / "1_alpha_0_3_3.npz"
    out = tmp_path / "kept.npz"
    args = ["generate", "--checkpoint", str(stage2 / "mmag"), "--audio", str(tiny_corpus / "wave16k" / "1_alpha_0_3_3.wav"),
            "--num-iter", "3", "--steps", "5", "--no-progress", "--hint", str(src)]
    assert main(args + ["--hint-parts", "hands", "--hint-frames", "0:120", "--out", str(out)]) == 0
    got = load_motion(out).poses.reshape(n, 55, 3)[:, list(PART_JOINTS["hands"])]
    rec, _ = _reconstruction(gen, make_hint(gen, motion, n, frames=[(0, 120)], parts=("hands",)))
    d = decoder_context(gen)
    np.testing.assert_allclose(got[: 120 - d], rec.reshape(n, 55, 3)[: 120 - d, list(PART_JOINTS["hands"])], atol=1e-4)
    keep = HintSpec(str(src), frames="0:120").resolve(n)
    redo = HintSpec(str(src), regenerate_frames="0:120").resolve(n)
    assert keep[1] == redo[1] == [(0, 120)] and keep[3] and not redo[3]
