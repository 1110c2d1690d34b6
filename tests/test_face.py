"""The face: the synthetic corpus's face follows its audio, and the face measures (EMAGE's vertex MSE and LVD,
the coefficient-space errors, lip sync) compute what they say."""

import numpy as np
import pytest
import scipy.signal

from magjax.eval import face
from magjax.eval.shuffle import shuffle
from magjax.readers.beat2 import Beat2Corpus


def test_mse_and_lvd_are_emages_errors():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(50, 7))
    mse, lvd = face.mse_lvd(gt + 0.5, gt)
    assert mse == pytest.approx(0.25) and lvd == pytest.approx(0.0, abs=1e-12)  # an offset: no step differs
    ramp = gt + 0.01 * np.arange(50)[:, None]
    mse, lvd = face.mse_lvd(ramp, gt)
    assert lvd == pytest.approx(0.01) and mse == pytest.approx(np.mean((0.01 * np.arange(50)) ** 2))
    assert face.mse_lvd(gt[:40], gt) == face.mse_lvd(gt[:40], gt[:40])  # cut to the shorter


def test_face_params_hold_the_jaw_and_the_coefficients():
    poses = np.zeros((4, 165), np.float32)
    poses[:, 66:69] = [0.3, 0.0, 0.1]
    poses[:, 0:66] = 1.0  # the rest of the body does not enter
    e = np.arange(400, dtype=np.float32).reshape(4, 100)
    p = face.face_params(poses, e)
    assert p.shape == (4, 103)
    np.testing.assert_allclose(p[:, :3], [[0.3, 0.0, 0.1]] * 4, rtol=1e-6)
    np.testing.assert_array_equal(p[:, 3:], e)
    np.testing.assert_array_equal(face.face_params(poses, None)[:, 3:], 0)


def _rodrigues(aa):
    theta = np.linalg.norm(aa)
    k = aa / theta
    kx = np.asarray([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


@pytest.mark.slow
def test_face_mesh_poses_the_jaw_and_expressions_alone(smplx_model_file, tmp_path):
    """Against linear blend skinning written out here from the file's arrays: the shape and expression blend
    shapes, then the jaw's rotation about its joint for the vertices it weighs (the test file has no pose
    correctives; its copy here no mean hand pose, which smplx adds to the zero hands as EMAGE's evaluation has
    it); the body's other joints, the root and the translation do not move the face's vertices; more frames than
    one smplx call holds give the same vertices."""
    with np.load(smplx_model_file) as d:
        arrays = dict(d)
    arrays["hands_meanl"] = np.zeros_like(arrays["hands_meanl"])
    arrays["hands_meanr"] = np.zeros_like(arrays["hands_meanr"])
    path = tmp_path / "smplx" / "SMPLX_NEUTRAL.npz"
    path.parent.mkdir()
    np.savez(path, **arrays)
    mesh = face.FaceMesh(str(path))
    v_template, dirs, reg, w = (np.asarray(arrays[k], np.float64) for k in ("v_template", "shapedirs", "J_regressor", "weights"))
    rng = np.random.default_rng(1)
    n = face.CHUNK + 7
    poses = rng.normal(scale=0.3, size=(n, 165)).astype(np.float32)
    e = rng.normal(size=(n, 100)).astype(np.float32)
    betas = rng.normal(size=300).astype(np.float32)
    got = mesh.vertices(poses, e, betas)
    assert got.shape == (n, len(v_template), 3)
    for t in (0, n - 1):
        v = v_template + dirs[:, :, :10] @ betas[:10] + dirs[:, :, 10:20] @ e[t, :10]  # the file: 10 betas, 10 coefficients
        j22 = reg[22] @ v
        r = _rodrigues(poses[t, 66:69].astype(np.float64))
        want = v + w[:, 22:23] * ((v - j22) @ r.T + j22 - v)
        np.testing.assert_allclose(got[t], want, rtol=0, atol=2e-5)
    other = poses.copy()
    other[:, :66] = 0
    other[:, 69:] = 0
    np.testing.assert_allclose(mesh.vertices(other, e, betas), got, rtol=0, atol=1e-6)


def test_lip_sync_separates_the_audio_from_shuffled_audio(tiny_corpus):
    corpus = Beat2Corpus(tiny_corpus)
    own, shuffled = [], []
    for clip in corpus.ids():
        s = corpus.load(clip)
        a, _, _ = shuffle(s.audio, s.words, how="phrases", seed=0)
        own.append(face.lip_sync(s.motion.poses, s.audio))
        shuffled.append(face.lip_sync(s.motion.poses, a))
    assert min(own) > 0.6 and max(shuffled) < 0.3 and np.mean(shuffled) < 0.15, (own, shuffled)
    assert face.lip_sync(np.zeros((300, 165)), s.audio) == 0.0  # a still jaw


def test_the_synthetic_face_follows_the_speech(tiny_corpus):
    """The mouth opens with the syllables, shaped by the vowel; the brows rise on the accents; the eyes blink a few
    times a minute; the coefficients past the tenth stay zero, and the face rests in the pauses."""
    corpus = Beat2Corpus(tiny_corpus)
    s = corpus.load("1_alpha_0_1_1")
    e = s.motion.expressions
    np.testing.assert_array_equal(e[:, 10:], 0)
    loud = face.syllable_loudness(s.audio, s.num_frames)
    speaking = loud > np.percentile(loud, 60)
    assert np.corrcoef(e[:, 0], loud)[0, 1] > 0.5  # the mouth opening with the loudness
    assert np.abs(e[speaking, 1]).mean() > 4 * np.abs(e[~speaking, 1]).mean()  # vowel openness while speaking
    assert np.abs(e[speaking, 2]).mean() > 4 * np.abs(e[~speaking, 2]).mean()
    peaks, _ = scipy.signal.find_peaks(e[:, 5], height=0.5)
    assert 2 <= len(peaks) <= 12  # blinks in 12 s
    assert np.all(np.diff(peaks) >= 3)  # each a brief closure
    brows = e[:, 3]
    words = [w for w in s.words if w.word]
    assert brows[[min(int(w.start * 30) + 2, s.num_frames - 1) for w in words[:1]]].max() > 0.2  # the phrase's first accent


def test_the_face_parts_loss_terms_are_emages():
    """The face part's terms: the coefficients' MSE and the L1 of their first and second frame differences (EMAGE's
    face trainer), over the coefficient columns only (the jaw's rot6d has the rotation terms)."""
    import jax.numpy as jnp

    from magjax.core.parts import PARTS
    from magjax.models.vae_losses import root_terms

    spec = PARTS["face"]
    t = np.arange(8, dtype=np.float32)
    gt = np.zeros((1, 8, spec.dim), np.float32)
    pred = gt.copy()
    pred[..., :6] = 5.0  # the jaw's columns: not these terms'
    pred[..., 6:] = 0.1 * t[None, :, None] ** 2  # second differences 0.2, first 0.1 (2t + 1)
    out = {k: float(v) for k, v in root_terms(jnp.asarray(gt), jnp.asarray(pred), spec).items()}
    assert set(out) == {"expressions", "expressions_vel", "expressions_acc"}
    assert out["expressions"] == pytest.approx(np.mean((0.1 * t**2) ** 2), rel=1e-5)
    assert out["expressions_vel"] == pytest.approx(np.mean(0.1 * (2 * t[:-1] + 1)), rel=1e-5)
    assert out["expressions_acc"] == pytest.approx(0.2, rel=1e-5)


def test_reproduce_tables_gives_every_row_the_faces_columns():
    """``python -m scripts.bench tables --face``: the tables of rows that carry the face's measures gain its three columns, each
    row its own values (a row without them, e.g. a body-only report beside, left blank); body-only reports print
    the body's columns alone."""
    from scripts.bench import tables as mod
    body = {"fgd": 0.1, "bc": 0.5, "diversity": 3.0}
    face = lambda k: {**body, "face_coef_mse": 0.001 * k, "face_coef_lvd": 0.002 * k, "lip_sync_r": 0.1 * k}
    rep = lambda rows, **kw: {"kind": "mmag", "rows": rows, "setting": {"name": "beat2"}, "protocol": "emage", **kw}
    reports = {"mmag_mag_on_vae": rep([face(1), face(9)]), "mmag_mag_on_mta_vae": rep([face(2), face(9)])}
    text = mod.format_tables(reports, {1}, synthetic=True, random_clap=True, own_evaluator=True, scale="tiny")
    assert "| method | FGD x10 | BC x10 | Diversity | face MSE | LVD | lip-sync r |" in text
    assert "| MAG (VAE) | 1.000 | 5.000 | 3.000 | 0.0010 | 0.0020 | +0.100 |" in text
    assert "| MAG (MTA-VAE) | 1.000 | 5.000 | 3.000 | 0.0020 | 0.0040 | +0.200 |" in text
    plain = mod.format_tables({"mmag_mag_on_vae": rep([body, body])}, {1}, synthetic=True, random_clap=True,
                              own_evaluator=True, scale="tiny")
    assert "| method | FGD x10 | BC x10 | Diversity |\n" in plain and "lip-sync" not in plain
