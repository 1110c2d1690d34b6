"""VRM expressions from the generated face (magjax.output.expressions): aa from the jaw; with a head mesh the mouth's
spread and rounding and the eyes' closing, read from the expressed mesh."""

import numpy as np
import pytest

from magjax.output.expressions import JAW_OPEN, VRM_EXPRESSIONS, vrm_expressions
from magjax.web.face_mesh import HeadMesh


def _head() -> HeadMesh:
    """A head: a lower lip of 5 vertices (on the jaw) from corner to corner, and above and below each eye two
    lid vertices; expression 0 spreads the corners 20%, 1 rounds them 20%, 2 brings the upper lids onto the lower."""
    lip = [(x, -0.08, 0.09) for x in np.linspace(-0.025, 0.025, 5)]
    eyes = ((0.03, 0.0, 0.08), (-0.03, 0.0, 0.08))
    lids = [(ex, ey + dy, ez + 0.01) for ex, ey, ez in eyes for dy in (0.006, -0.006)]
    rest = np.asarray(lip + lids + [(0.0, 0.1, 0.0)], np.float32)
    jaw = np.asarray([0.8] * 5 + [0.0] * 4 + [0.0], np.float32)
    morphs = np.zeros((3, len(rest), 3), np.float32)
    morphs[0, :5, 0] = rest[:5, 0] * 0.2
    morphs[1, :5, 0] = -rest[:5, 0] * 0.2
    morphs[2, [5, 7], 1] = -0.012  # each upper lid down to its lower one
    return HeadMesh(rest, jaw, morphs, np.zeros((0, 3), np.uint32), (0.0, -0.05, 0.02), "test", eyes)


def _weights(jaw: float, coeffs, head=None) -> dict:
    poses = np.zeros((1, 165))
    poses[0, 66] = jaw  # the jaw opens about x
    names, w = vrm_expressions(poses, np.asarray([coeffs], np.float64), head)
    return dict(zip(names, w[0], strict=True))


def test_the_jaw_opens_aa_alone_without_a_head():
    assert _weights(JAW_OPEN / 2, [0, 0, 0]) == {"aa": pytest.approx(0.5)}
    assert _weights(2 * JAW_OPEN, [0, 0, 0])["aa"] == 1.0


def test_spread_rounded_and_closed_eyes_from_the_expressed_mesh():
    head = _head()
    rest = _weights(0.0, [0, 0, 0], head)
    assert tuple(rest) == VRM_EXPRESSIONS and all(v == pytest.approx(0, abs=1e-6) for v in rest.values())
    closed = _weights(0.0, [1, 0, 0], head)
    assert closed["ee"] == pytest.approx(1) and closed["ih"] == closed["ou"] == closed["oh"] == 0 and closed["aa"] == 0
    opened = _weights(JAW_OPEN, [1, 0, 0], head)
    assert opened["ih"] == pytest.approx(1) and opened["ee"] == pytest.approx(0) and opened["aa"] == 1
    half = _weights(0.0, [0, 0.5, 0], head)
    assert half["ou"] == pytest.approx(0.1 / 0.15) and half["ee"] == 0  # a 10% narrowing of the 15% that is full
    assert _weights(JAW_OPEN, [0, 1, 0], head)["oh"] == pytest.approx(1)
    assert _weights(0.0, [0, 0, 1], head)["blink"] == pytest.approx(1)
    assert _weights(0.0, [0, 0, 0.3], head)["blink"] == pytest.approx(0.3 / 0.6)  # 30% closed of the 60% that is full
