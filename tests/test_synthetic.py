import hashlib

import librosa
import numpy as np
import pytest

from magjax.body import default_body_model, foot_contact
from magjax.body.frames import joint_positions
from magjax.core.errors import MagjaxError
from magjax.readers.beat2 import Beat2Corpus
from magjax.readers.configs import SyntheticConfig
from magjax.readers.synthetic import make_synthetic_corpus


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_layout_and_determinism(tiny_corpus, tmp_path):
    for sub, ext in (("smplxflame_30", ".npz"), ("wave16k", ".wav"), ("textgrid", ".TextGrid")):
        assert len(list((tiny_corpus / sub).glob("*" + ext))) == 6
    assert (tiny_corpus / "train_test_split.csv").read_text().startswith("id,type\n1_alpha_0_1_1,train\n")
    assert "not BEAT2" in (tiny_corpus / "README.txt").read_text()
    cfg = SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0)
    make_synthetic_corpus(tmp_path / "again", cfg)
    assert _digest(tmp_path / "again") == _digest(tiny_corpus)
    make_synthetic_corpus(tmp_path / "other", SyntheticConfig(speakers=2, minutes=0.6, clip_seconds=12.0, seed=1))
    assert _digest(tmp_path / "other") != _digest(tiny_corpus)


def test_config_errors():
    with pytest.raises(MagjaxError, match="need at least 3"):
        SyntheticConfig(minutes=0.2, clip_seconds=30)
    with pytest.raises(MagjaxError, match="--speakers must be in 1..10"):
        SyntheticConfig(speakers=11)


def test_audio_is_speech_like(tiny_corpus):
    seq = Beat2Corpus(tiny_corpus).load("1_alpha_0_1_1")
    rms = librosa.feature.rms(y=seq.audio, frame_length=512, hop_length=160)[0]  # 100 frames/s
    silent = rms < 0.05 * rms.max()
    assert 0.1 < silent.mean() < 0.6  # pauses between phrases
    # loudness inside words is high, in the silent intervals of the TextGrid it is low
    t = np.arange(len(rms)) / 100
    in_words = np.zeros_like(silent)
    for w in seq.words:
        if w.word:
            in_words |= (t >= w.start + 0.03) & (t <= w.end - 0.03)
    assert rms[in_words].mean() > 8 * rms[~in_words].mean() or np.median(rms[in_words]) > 8 * np.median(rms[~in_words])
    # voiced: a clear pitch in the speaker's range
    f0 = librosa.yin(seq.audio[:48000], fmin=70, fmax=400, sr=16000)
    assert 70 < np.median(f0) < 300


def test_motion_is_valid_and_differs_by_speaker(tiny_corpus):
    corpus = Beat2Corpus(tiny_corpus)
    body = default_body_model()
    spans = []
    for clip in ("1_alpha_0_1_1", "2_bravo_0_1_1"):
        m = corpus.load(clip, audio=False).motion
        assert np.all(np.isfinite(m.poses)) and np.abs(m.poses).max() < np.pi
        j = joint_positions(body, m.poses, m.betas, m.trans)
        assert j[:, 15, 1].min() > j[:, 0, 1].max()  # head stays above the pelvis: upright
        assert j[:, [20, 21], 1].max() < j[:, 15, 1].min()  # hands below the head
        speed = np.linalg.norm(np.diff(j[:, [20, 21]], axis=0), axis=-1).mean() * 30
        assert 0.05 < speed < 1.5  # wrists move at a human pace (m/s)
        spans.append((m.betas[:10], j[:, [20, 21], 1].std()))
    assert np.abs(spans[0][0] - spans[1][0]).max() > 0.1  # body shape per speaker


def _audio_features(seq):
    env = librosa.feature.rms(y=seq.audio, frame_length=1066, hop_length=533)[0][: seq.num_frames]
    onset = librosa.onset.onset_strength(y=seq.audio, sr=16000, hop_length=533)[: seq.num_frames]
    x = np.stack([env, onset], -1)
    return np.concatenate([np.roll(x, lag, axis=0) for lag in range(-15, 16)] + [np.ones((len(x), 1))], -1)


def test_a_model_that_listens_beats_one_that_does_not(tmp_path):
    """Ridge regression from audio to wrist height beats the audio-blind (mean) predictor on test clips."""
    root = tmp_path / "c"
    make_synthetic_corpus(root, SyntheticConfig(speakers=2, minutes=1.5, clip_seconds=18.0, seed=3))
    corpus = Beat2Corpus(root)
    body = default_body_model()

    def data(split, spk):
        xs, ys = [], []
        for seq in corpus.sequences(split, speakers=[spk]):
            j = joint_positions(body, seq.motion.poses, seq.motion.betas)
            xs.append(_audio_features(seq))
            ys.append(j[:, [20, 21], 1] - j[:, [15], 1])
        return np.concatenate(xs), np.concatenate(ys)

    contact = np.concatenate([
        np.asarray(foot_contact(joint_positions(body, s.motion.poses, s.motion.betas, s.motion.trans)))
        for s in corpus.sequences(audio=False, text=False)
    ])
    assert 0.9 < contact.mean() < 1.0  # mostly standing, with the occasional step
    for spk in (1, 2):
        x, y = data("train", spk)
        w = np.linalg.solve(x.T @ x + 0.1 * np.eye(x.shape[1]), x.T @ y)
        xt, yt = data("test", spk)
        r2 = 1 - ((xt @ w - yt) ** 2).mean() / ((y.mean(0) - yt) ** 2).mean()
        assert r2 > 0.15, (spk, r2)


def test_onsets_are_the_accents_and_the_motion_beats_on_them(tmp_path):
    """The audio's onsets are sparse (the pitch accents, ~2 per second, not every syllable) and the ground-truth
    motion's beats sit on them: BC against its own audio clearly beats BC against the same audio shuffled
    in 1-s blocks (measured on the default corpus: 0.713 vs 0.639; the corpus before accents: 0.634 vs 0.599)."""
    from magjax.eval.metrics import audio_beats, beat_consistency, joint_speed
    from magjax.eval.shuffle import shuffle_seconds

    root = tmp_path / "c"
    make_synthetic_corpus(root, SyntheticConfig(speakers=2, minutes=2.0, clip_seconds=20.0, seed=1))
    corpus = Beat2Corpus(root)
    body = default_body_model()
    fk = lambda m: joint_positions(body, m.poses, m.betas, m.trans)
    seqs = list(corpus.sequences())
    joints = [fk(s.motion) for s in seqs]
    mean_vel = np.mean(np.concatenate([joint_speed(j) for j in joints]), axis=0)
    rate = np.mean([len(audio_beats(s.audio, n_frames=s.num_frames)) / (s.num_frames / 30 - 2) for s in seqs])
    assert 1.2 < rate < 2.8, rate  # per-syllable onsets would give ~6 per second
    own = np.mean([beat_consistency(j, s.audio, mean_velocity=mean_vel) for j, s in zip(joints, seqs, strict=True)])
    shuffled = np.mean([beat_consistency(j, shuffle_seconds(s.audio, seed=k), mean_velocity=mean_vel)
                        for j, s in zip(joints, seqs, strict=True) for k in range(2)])
    assert own > shuffled + 0.04, (own, shuffled)
