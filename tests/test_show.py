import pickle

import numpy as np
import pytest
import soundfile

from magjax.body import forward_kinematics, load_smplx_model
from magjax.cli import main
from magjax.core.errors import DataError
from magjax.readers.beat2 import Beat2Corpus
from magjax.readers.show import convert_show


def _clip(rng, n):
    return {
        "width": 1280, "height": 720, "center": np.zeros(2), "batch_size": n, "camera_transl": np.zeros(3),
        "focal_length": 5000.0,
        "global_orient": rng.normal(scale=0.1, size=(n, 3)).astype(np.float32),
        "body_pose_axis": rng.normal(scale=0.3, size=(n, 21, 3)).astype(np.float32),
        "jaw_pose": rng.normal(scale=0.1, size=(n, 3)).astype(np.float32),
        "leye_pose": np.zeros((n, 3), np.float32), "reye_pose": np.zeros((n, 3), np.float32),
        "left_hand_pose": rng.normal(size=(n, 12)).astype(np.float32),
        "right_hand_pose": rng.normal(size=(n, 12)).astype(np.float32),
        "expression": rng.normal(size=(n, 100)).astype(np.float32),
        "betas": rng.normal(size=300).astype(np.float32),
        "transl": rng.normal(scale=0.1, size=(n, 3)).astype(np.float32),
        "pose_embedding": np.zeros((n, 32), np.float32),
    }


@pytest.fixture
def show_root(tmp_path):
    """A SHOW-layout tree: 4 speakers x 3 clips (one of them 2 s long, to be dropped), 22.05 kHz wavs."""
    rng = np.random.default_rng(0)
    root = tmp_path / "SHOW"
    for speaker in ("chemistry", "conan", "oliver", "seth"):
        for k, seconds in enumerate((4, 5, 2, 6)):
            d = root / speaker / f"video_{speaker}.mp4"
            d.mkdir(parents=True, exist_ok=True)
            name = f"{1000 + k}-00_00_{10 * k:02d}-00_00_{10 * k + seconds:02d}"
            with open(d / f"{name}.pkl", "wb") as fh:
                pickle.dump(_clip(rng, 30 * seconds), fh)
            soundfile.write(d / f"{name}.wav", 0.1 * rng.normal(size=22050 * seconds), 22050)
    return root


def test_pickles_need_trust(show_root, tmp_path):
    with pytest.raises(DataError, match="--trust-pickle"):
        convert_show(str(show_root), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_pca_hands_need_a_model(show_root, tmp_path):
    with pytest.raises(DataError, match="12 PCA coefficients; pass --smplx-model"):
        convert_show(str(show_root), str(tmp_path / "out"), trust_pickle=True)


@pytest.mark.torch
def test_convert_and_read_back_matches_smplx_pca_hands(show_root, tmp_path, smplx_model_file):
    torch = pytest.importorskip("torch")
    smplx = pytest.importorskip("smplx")
    out = tmp_path / "show"
    code = main(["make-data", "show", "--src", str(show_root), "--out", str(out), "--trust-pickle",
                 "--smplx-model", str(smplx_model_file)])
    assert code == 0
    corpus = Beat2Corpus(out)
    assert len(corpus) == 12  # the 2 s clips are dropped
    assert {corpus.speaker_of(c).name for c in corpus.ids()} == {"chemistry", "conan", "oliver", "seth"}
    assert corpus.speaker_set.num_speakers == 4
    for speaker in (1, 2, 3, 4):
        splits = sorted(corpus.load(c, audio=False).split for c in corpus.ids(speakers=[speaker]))
        assert splits == ["test", "train", "val"]
    index = (out / "show_index.csv").read_text().splitlines()
    assert index[0] == "id,show_path" and len(index) == 13
    clip_id, rel = index[1].split(",")
    seq = corpus.load(clip_id)
    assert seq.audio.shape[0] == pytest.approx(seq.duration * 16000, abs=2) and seq.emotion == "neutral"
    with open(show_root / f"{rel}.pkl", "rb") as fh:
        raw = pickle.load(fh)
    n = seq.num_frames
    model = smplx.create(str(smplx_model_file.parent.parent), model_type="smplx", ext="npz", use_pca=True,
                         num_pca_comps=12, flat_hand_mean=False, num_betas=10, num_expression_coeffs=10, batch_size=n)
    t = lambda k: torch.from_numpy(np.asarray(raw[k]).reshape(n, -1))
    with torch.no_grad():
        ref = model(betas=torch.from_numpy(np.tile(raw["betas"][:10], (n, 1))), expression=t("expression")[:, :10],
                    transl=t("transl"), global_orient=t("global_orient"), body_pose=t("body_pose_axis"),
                    jaw_pose=t("jaw_pose"), leye_pose=t("leye_pose"), reye_pose=t("reye_pose"),
                    left_hand_pose=t("left_hand_pose"), right_hand_pose=t("right_hand_pose")).joints[:, :55].numpy()
    ours = forward_kinematics(load_smplx_model(smplx_model_file), seq.motion.poses, seq.motion.betas,
                              seq.motion.expressions, seq.motion.trans)
    np.testing.assert_allclose(np.asarray(ours), ref, atol=1e-5)


def test_split_json_and_missing_root(show_root, tmp_path, smplx_model_file):
    rels = sorted(str(p.relative_to(show_root).with_suffix("")) for p in show_root.rglob("*.pkl"))
    split = tmp_path / "train_val_test.json"
    import json

    split.write_text(json.dumps({"train": rels[:6], "val": [], "test": rels[6:8]}))
    info = convert_show(str(show_root), str(tmp_path / "o"), trust_pickle=True, smplx_model=str(smplx_model_file),
                        split_json=str(split))
    corpus = Beat2Corpus(tmp_path / "o")
    assert info["sequences"] == len(corpus) <= 8
    assert set(corpus.ids("val")) == set()
    with pytest.raises(DataError, match="SHOW root not found"):
        convert_show(str(tmp_path / "none"), str(tmp_path / "o2"), trust_pickle=True)
