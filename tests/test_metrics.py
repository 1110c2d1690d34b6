import numpy as np
import pytest

from magjax.eval import metrics as M


def test_frechet_distance_of_a_set_with_itself_is_zero():
    x = np.random.default_rng(0).normal(size=(500, 8))
    assert abs(M.frechet_distance(x, x)) < 1e-8


def test_frechet_distance_matches_the_gaussian_closed_form():
    rng = np.random.default_rng(1)
    n, mu1, mu2 = 200_000, np.asarray([0.0, 1.0, -2.0]), np.asarray([0.5, 0.0, 1.0])
    s1, s2 = np.asarray([1.0, 4.0, 0.25]), np.asarray([2.0, 1.0, 1.0])
    a = mu1 + np.sqrt(s1) * rng.normal(size=(n, 3))
    b = mu2 + np.sqrt(s2) * rng.normal(size=(n, 3))
    exact = np.sum((mu1 - mu2) ** 2) + np.sum(s1 + s2 - 2 * np.sqrt(s1 * s2))
    assert M.frechet_distance(a, b) == pytest.approx(exact, rel=0.02)
    with pytest.raises(ValueError, match="same D"):
        M.frechet_distance(a, b[:, :2])


def test_alignment_score_formula():
    onsets = np.asarray([1.0, 2.0, 3.5])
    assert M.beat_alignment_score(onsets, onsets, 0.3) == 1.0
    for delta in (0.05, 0.1, 0.3):
        assert M.beat_alignment_score(onsets + delta, onsets, 0.3) == pytest.approx(np.exp(-delta**2 / (2 * 0.09)))
    assert M.beat_alignment_score([], onsets, 0.3) == 0.0  # no motion beat: every onset scores 0
    # nearest beat counts: extra motion beats never lower the score
    assert M.beat_alignment_score(np.r_[onsets, 0.2, 5.0], onsets, 0.3) == 1.0


def _clicks(times, seconds, sr=16000):
    y = np.zeros(int(seconds * sr), np.float32)
    for t in times:
        i = int(t * sr)
        y[i : i + 400] = 0.8 * np.hanning(400) * np.sin(2 * np.pi * 1000 * np.arange(400) / sr)
    return y


def _joints_with_minima(frames, minima_frames, fps=30):
    """Upper-body joints swinging so that their speed has minima (but stays above threshold) at the given frames."""
    t = np.arange(frames)
    speed = 2.0 + 1e-3 * t  # a slow ramp: no spurious float-noise minima between the dips
    for m in minima_frames:
        speed -= 1.0 * np.exp(-0.5 * ((t - m) / 3.0) ** 2)
    pos = (np.cumsum(speed) - speed / 2) / fps  # 1-D path whose central-difference speed is symmetric about m
    joints = np.zeros((frames, 55, 3))
    joints[:, :, 0] = pos[:, None]
    return joints


def test_bc_is_one_when_motion_beats_sit_on_the_onsets_and_falls_with_offset():
    fps, seconds = 30, 20
    onsets = np.arange(3.0, 17.0, 1.3)
    audio = _clicks(onsets, seconds)
    n = seconds * fps
    detected = M.audio_beats(audio, n_frames=n) + 2.0  # onset times are relative to the 2 s margin, as in EMAGE
    nearest = np.min(np.abs(detected[:, None] - onsets[None]), axis=1)
    # librosa places onsets up to ~2 hops (64 ms) after the click starts
    assert np.all(nearest < 0.08) and all(np.min(np.abs(detected - t)) < 0.08 for t in onsets)
    mean_vel = np.ones(55)
    exact = [int(round(t * fps)) for t in onsets]
    bc = M.beat_consistency(_joints_with_minima(n, exact), audio, mean_velocity=mean_vel, emage_offset=False)
    assert bc > 0.9
    shifted = M.beat_consistency(_joints_with_minima(n, [m + 9 for m in exact]), audio, mean_velocity=mean_vel,
                                 emage_offset=False)  # 0.3 s late
    beats = (np.asarray(exact) + 9) / fps  # where the motion beats were placed
    d = np.min(np.abs(detected[:, None] - beats[None]), axis=1)
    assert shifted == pytest.approx(np.mean(np.exp(-(d**2) / (2 * 0.09))), abs=0.02)
    assert shifted < bc
    assert M.dataset_beat_consistency([bc, shifted], [600, 1200]) == pytest.approx((bc * 480 + shifted * 1080) / 1560)


@pytest.mark.parametrize("tail, heard", [(0.3, [17.6]), (0.5, [17.6, 18.4]), (3.0, [17.6, 18.4, 19.0, 19.6])])
def test_bc_audio_window_ends_where_emage_ends_it(tail, heard):
    """EMAGE's original rule: onsets from 2 s in up to min(motion end, file end - 2 s). A wav 0.3 s or 0.5 s
    longer than its 20-s motion loses its onsets after 18.3 s or 18.5 s; one 3 s longer loses none."""
    sr, fps, seconds = 16000, 30, 20
    clicks = [5.0, 17.6, 18.4, 19.0, 19.6]
    audio = _clicks(clicks, seconds + tail)
    n = seconds * fps
    y = M.audio_window(audio, n_frames=n)
    assert len(y) == min(int(sr / fps * n), len(audio) - 32000) - 32000  # the written rule, in samples
    detected = M.audio_beats(audio, n_frames=n) + 2.0
    found = [t for t in clicks if np.min(np.abs(detected - t)) < 0.08]
    assert found == [5.0] + heard
    # the file's length can be given apart from the audio passed in (as the motion's own audio, say)
    part = audio[: int(sr / fps * n)]
    np.testing.assert_array_equal(M.audio_beats(part, n_frames=n, file_samples=len(audio)), M.audio_beats(audio, n_frames=n))
    if tail > 2.0:  # nothing trimmed at the end: the motion's end rules
        np.testing.assert_array_equal(y, audio[32000 : int(sr / fps * n)])
    # the newer tools end at (T - 60) / 30 s whatever the file's length
    assert len(M.audio_window(audio, n_frames=n, end="margin")) == int((n - 60) / fps * sr) - 32000
    mean_vel = np.ones(55)
    joints = _joints_with_minima(n, [int(round(t * fps)) for t in clicks])
    whole = M.beat_consistency(joints, audio, mean_velocity=mean_vel, emage_offset=False)
    assert whole == pytest.approx(M.beat_consistency(joints, part, mean_velocity=mean_vel, emage_offset=False,
                                                     file_samples=len(audio)))
    with pytest.raises(ValueError, match="unknown BC audio end"):
        M.audio_window(audio, n_frames=n, end="motion")


def test_emage_audio_reading_round_trips_through_22050_hz(tmp_path):
    import soundfile

    sr = 16000
    t = np.arange(3 * sr) / sr
    y = (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32)
    soundfile.write(tmp_path / "a.wav", y, sr)
    z = M.load_audio_like_emage(str(tmp_path / "a.wav"))
    assert z.dtype == np.float32 and abs(len(z) - len(y)) <= 1  # back at 16 kHz
    assert not np.array_equal(z[: len(y)], y)  # resampled twice, not the stored samples
    assert np.max(np.abs(z[100 : len(y) - 100] - y[100 : len(y) - 100])) < 0.01  # a band-limited tone survives


def test_emage_threshold_index_quirk_is_selectable():
    n = 600
    joints = _joints_with_minima(n, [200, 400])
    a = M.motion_beats(joints, np.ones(55), threshold=0.3, emage_offset=True)
    b = M.motion_beats(joints, np.ones(55), threshold=0.3, emage_offset=False)
    np.testing.assert_allclose(b[3], (np.asarray([200, 400]) - 60) / 30)  # slice-relative seconds
    assert len(a[3]) == len(b[3])  # speed stays above the threshold everywhere here, so both agree
    slow = joints.copy()
    slow[:146] = slow[146]  # still until frame 146: the quirk looks up the beat at frame 200 at frame 140
    assert len(M.motion_beats(slow, np.ones(55), emage_offset=True)[3]) < len(M.motion_beats(slow, np.ones(55), emage_offset=False)[3])


def test_l1_diversity():
    assert M.l1_diversity([np.ones((50, 55, 3))]) == 0.0
    x = np.zeros((2, 55, 3))
    x[1] = 2.0
    assert M.l1_diversity([x]) == pytest.approx(165.0)  # |0 - 1| + |2 - 1| per dim, 165 dims, over 2 frames
    assert M.l1_diversity([x, np.ones((2, 55, 3))]) == pytest.approx(165.0 * 2 / 4)


def test_joint_speed():
    x = np.zeros((5, 1, 3))
    x[:, 0, 0] = np.arange(5) * 0.1
    np.testing.assert_allclose(M.joint_speed(x), 3.0)  # 0.1 m per frame at 30 fps


def test_wrist_loudness_correlation_known_answers():
    from magjax.eval.metrics import loudness_envelope, wrist_loudness_correlation

    sr, n = 16000, 300  # 10 s
    t = np.arange(sr * 10) / sr
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 0.3 * t)  # slow loudness swell
    audio = (env * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
    loud = loudness_envelope(audio, n)
    assert np.corrcoef(loud, np.interp(np.arange(n) / 30, t, np.log(env * 0.707 + 1e-4)))[0, 1] > 0.95
    joints = np.zeros((n, 55, 3))
    joints[:, 20:22, 1] = loud[:, None]  # hands rise exactly with loudness
    assert wrist_loudness_correlation(joints, audio) == pytest.approx(1.0, abs=1e-9)
    joints[:, 20:22, 1] = -loud[:, None]
    assert wrist_loudness_correlation(joints, audio) == pytest.approx(-1.0, abs=1e-9)
    joints[:, 20:22, 1] = np.random.default_rng(0).normal(size=(n, 1))
    assert abs(wrist_loudness_correlation(joints, audio)) < 0.2  # unrelated motion
    joints[:, 20:22, 1] = 0.3
    assert wrist_loudness_correlation(joints, audio) == 0.0  # still hands: defined as no coupling


def test_show_setting_keeps_upper_body_and_hands():
    from magjax.core.errors import DataError
    from magjax.core.parts import PARTS
    from magjax.eval.evaluate import _fgd_input, setting

    es = setting("show")
    assert es.sigma == 0.5 and set(es.joints) == set(PARTS["upper"].joints) | set(PARTS["hands"].joints)
    assert setting("beat2").sigma == 0.3 and setting("beat2").joints is None
    poses = np.random.default_rng(0).normal(scale=0.3, size=(4, 165)).astype(np.float32)
    x = _fgd_input(poses, es).reshape(4, 55, 6)
    identity = np.array([1, 0, 0, 0, 1, 0], np.float32)
    lower = [j for j in range(55) if j not in es.joints]
    assert np.allclose(x[:, lower], identity) and not np.allclose(x[:, list(es.joints)], identity)
    with pytest.raises(DataError, match="unknown evaluation setting"):
        setting("talkshow2")


def test_emage_protocol_scores_what_emages_test_loop_generates():
    from magjax.core.errors import DataError
    from magjax.eval.evaluate import scored_frames

    # a BEAT2-like file: 1905 frames (63.5 s) with 64.1 s of audio -> 63 whole seconds = 1890 frames, cut
    # to a multiple of 8 (1888), (1888 - 4) // 60 = 31 windows -> 31 * 60 + 4 = 1864 frames scored
    assert scored_frames(1905, int(64.1 * 16000), protocol="emage") == 1864
    assert scored_frames(1905, int(64.1 * 16000), protocol="full") == 1905
    # the audio can be the shorter one: 50.9 s of audio -> 1500 frames -> 1496 -> 24 windows -> 1444
    assert scored_frames(1905, int(50.9 * 16000), protocol="emage") == 1444
    # the model's own window: L = 32, 4 seed frames -> hop 28; 360 frames -> (360 - 4) // 28 = 12 -> 340
    assert scored_frames(360, 360 * 16000 // 30, protocol="emage", length=32, n_seed=4) == 340
    assert scored_frames(60, 60 * 16000 // 30, protocol="emage") == 0  # shorter than one window
    with pytest.raises(DataError, match="unknown protocol"):
        scored_frames(100, 100, protocol="paper")


def test_bc_recipes_by_name():
    from magjax.core.errors import DataError
    from magjax.eval.evaluate import setting

    old, new = setting("beat2"), setting("beat2-new")
    assert (old.threshold, old.bc_audio_end, old.bc_audio, old.fk_zero_root) == (0.3, "file", "emage", False)
    assert (new.threshold, new.bc_audio_end, new.bc_audio, new.fk_zero_root) == (0.1, "margin", "stored", True)
    assert setting("beat2", bc_audio="stored").bc_audio == "stored"
    with pytest.raises(DataError, match="unknown BC audio reading"):
        setting("beat2", bc_audio="22k")


def test_random_window_baseline_draws_real_windows_as_many_times_as_the_method_samples(tiny_corpus):
    from magjax.eval.evaluate import _baselines
    from magjax.readers.beat2 import Beat2Corpus

    corpus = Beat2Corpus(str(tiny_corpus))
    test = [corpus.load(i) for i in corpus.ids("test")]
    train = [s.motion.poses for s in corpus.sequences("train", audio=False, text=False)]
    windows_of = lambda p: np.lib.stride_tricks.sliding_window_view(p, (64, 165))[:, 0]  # [N, 64, 165]
    train_windows = [windows_of(p) for p in train if len(p) >= 64]
    still, windows = _baselines(corpus, test, seed=0, samples=3)
    assert [len(m) for m in still.motions] == [1] * len(test)
    for draws, s in zip(windows.motions, test, strict=True):
        assert len(draws) == 3 and all(d.shape == (s.num_frames, 165) for d in draws)
        assert not np.array_equal(draws[0], draws[1])  # independent draws
        for d in draws:  # every 64-frame piece is a window of some training sequence
            for a in range(0, s.num_frames - 63, 64):
                piece = d[a : a + 64]
                assert any((w == piece).all((1, 2)).any() for w in train_windows)
    one = _baselines(corpus, test, seed=0, samples=1)[1]
    np.testing.assert_array_equal(one.motions[0][0], windows.motions[0][0])  # the first draw does not depend on samples
