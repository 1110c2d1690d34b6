"""The face's measures: EMAGE's face vertex MSE and LVD, the same errors in coefficient space, and lip sync.

EMAGE scores the face on SMPL-X vertices posed by the jaw and the expression coefficients alone (the
ground truth's betas, every other joint, the root and the translation zero; beat2_emage.md, "Face"):
MSE is the mean squared vertex error over every vertex, coordinate and frame; LVD the mean absolute
difference of the two motions' frame-to-frame vertex steps (its newer tools' proper differences), printed
x1e8 and x1e5 in its table. Those need an SMPL-X model file (``face_vertices``, read by the ``smplx``
package, the ``torch`` extra). Without one the same two errors are taken over the face's parameters
(``face_params``: the jaw's axis-angle and the 100 coefficients), and they are always reported.

Lip sync (``lip_sync``) is magjax's: Pearson r, frame by frame, between how far the jaw is open (the
angle of its rotation) and the loudness of the audio at syllable scale. Scored against the true audio it
tells whether the mouth follows the speech: motion generated from phrase-shuffled audio scores near 0,
as "Does stage 2 listen?" does for the body (``magjax evaluate --controls``).

Dimension legend: T frames, V vertices; poses [T, 165] axis-angle (the jaw is joint 22: columns 66:69).
"""

from __future__ import annotations

import numpy as np

from magjax.body.kinematics import load_smplx_model
from magjax.core.conventions import FPS, SAMPLE_RATE
from magjax.core.errors import DataError
from magjax.core.parts import EXPRESSION_DIM
from magjax.eval.metrics import loudness_envelope

JAW = slice(66, 69)
TABLE_SCALE = {"vertices": {"mse": 1e8, "lvd": 1e5}, "coefficients": {"mse": 1.0, "lvd": 1.0}}  # EMAGE: MSE x1e8, LVD x1e5
CHUNK = 256  # frames per smplx call


def face_params(poses, expressions) -> np.ndarray:
    """[T, 103]: the jaw's axis-angle (3) and the expression coefficients (100) of a motion."""
    poses = np.asarray(poses, np.float64).reshape(len(poses), -1)
    e = np.zeros((len(poses), EXPRESSION_DIM))
    if expressions is not None:
        x = np.asarray(expressions, np.float64).reshape(len(poses), -1)[:, :EXPRESSION_DIM]
        e[:, : x.shape[1]] = x
    return np.concatenate([poses[:, JAW], e], 1)


def mse_lvd(pred, gt) -> tuple[float, float]:
    """EMAGE's two face errors of ``pred`` against ``gt`` (both [T, ...], cut to the shorter): the mean squared
    error, and the mean absolute difference of their frame-to-frame steps (LVD)."""
    n = min(len(pred), len(gt))
    p, g = np.asarray(pred[:n], np.float64), np.asarray(gt[:n], np.float64)
    lvd = float(np.mean(np.abs(np.diff(p, axis=0) - np.diff(g, axis=0)))) if n > 1 else 0.0
    return float(np.mean((p - g) ** 2)), lvd


class FaceMesh:
    """SMPL-X vertices posed by the jaw and the expressions only, from a model file (``smplx``, torch extra).

    ``vertices(poses [T, 165], expressions [T, 100], betas [B]) -> [T, V, 3]`` float32 metres, EMAGE's face
    input: the jaw of ``poses`` and the first E coefficients the model has (SMPL-X 2020: 100), ``betas``
    (the ground truth's) for the shape, every other joint, the root and the translation zero."""

    def __init__(self, smplx_model: str):
        body = load_smplx_model(smplx_model)  # checks the file (one line on a bad one) before torch reads it
        try:
            import smplx
            import torch
        except ImportError:
            raise DataError("the face vertex errors need the torch extra (pip install 'magjax[torch]'); without "
                            "--smplx-model they are reported in coefficient space") from None
        self._torch = torch
        self.num_betas, self.num_expressions = body.num_betas, body.num_expressions
        self.model = smplx.create(smplx_model, model_type="smplx", use_pca=False, num_betas=self.num_betas,
                                  num_expression_coeffs=self.num_expressions, batch_size=CHUNK)
        self.source = smplx_model

    def vertices(self, poses, expressions, betas) -> np.ndarray:
        """SMPL-X's face vertices [T, V, 3] of ``poses`` [T, 165] (the jaw's rotation), ``expressions`` [T, E] and
        ``betas``."""
        torch = self._torch
        n = len(poses)
        jaw = np.zeros((n, 3), np.float32)
        jaw[:] = np.asarray(poses, np.float32).reshape(n, -1)[:, JAW]
        expr = np.zeros((n, self.num_expressions), np.float32)
        k = min(self.num_expressions, EXPRESSION_DIM)
        expr[:, :k] = np.asarray(expressions, np.float32).reshape(n, -1)[:, :k]
        b = np.zeros((CHUNK, self.num_betas), np.float32)
        kb = min(self.num_betas, np.asarray(betas).reshape(-1).shape[0])
        b[:, :kb] = np.asarray(betas, np.float32).reshape(-1)[:kb]
        out = []
        with torch.no_grad():
            for a in range(0, n, CHUNK):
                m = min(CHUNK, n - a)
                j = np.zeros((CHUNK, 3), np.float32)
                e = np.zeros((CHUNK, self.num_expressions), np.float32)
                j[:m], e[:m] = jaw[a : a + m], expr[a : a + m]
                v = self.model(betas=torch.from_numpy(b), expression=torch.from_numpy(e), jaw_pose=torch.from_numpy(j)).vertices
                out.append(v.numpy()[:m])
        return np.concatenate(out)


def mouth_opening(poses) -> np.ndarray:
    """[T] radians: the angle of the jaw's rotation (0 closed)."""
    return np.linalg.norm(np.asarray(poses, np.float64).reshape(len(poses), -1)[:, JAW], axis=-1)


def syllable_loudness(audio, n_frames: int, sample_rate: int = SAMPLE_RATE, fps: int = FPS) -> np.ndarray:
    """[n_frames] log RMS loudness over 40-ms frames (a syllable's scale) every 10 ms, at the motion's frame times."""
    return loudness_envelope(audio, n_frames, sample_rate, fps, frame_s=0.04)


def lip_sync(poses, audio, *, sample_rate: int = SAMPLE_RATE, fps: int = FPS) -> float:
    """Pearson r between the jaw's opening (``mouth_opening``) and the audio's syllable-scale loudness, frame by
    frame over the motion (0 when either is constant)."""
    mouth = mouth_opening(poses)
    loud = syllable_loudness(audio, len(mouth), sample_rate, fps)
    if np.std(mouth) < 1e-9 or np.std(loud) < 1e-9:
        return 0.0
    return float(np.corrcoef(mouth, loud)[0, 1])
