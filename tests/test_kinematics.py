import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.spatial.transform import Rotation

from drake_cath.core.kinematics import ChainState, base_rotation, chord, so3_exp

L_SEG = 1.25e-3
P0 = np.array([0.01, -0.02, 0.03])
R0 = base_rotation([0.3, -0.5, 0.8], [1.0, 0.0, 0.0])


def finite_difference_jacobian(gamma, h=1e-6):
    x = gamma.ravel()
    columns = []
    for i in range(len(x)):
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        columns.append((ChainState(xp.reshape(-1, 3), L_SEG, P0, R0).p_W
                        - ChainState(xm.reshape(-1, 3), L_SEG, P0, R0).p_W) / (2 * h))
    return np.stack(columns, axis=-1)


rng = np.random.default_rng(7)
CASES = {
    "random": rng.normal(size=(10, 3)) * 0.3,
    "zero": np.zeros((10, 3)),
    "pure_torsion": np.column_stack([np.zeros((10, 2)), rng.normal(size=10) * 0.5]),
    "torsion_then_bend": np.array([[0, 0, 0.7], [0.2, 0, 0], [0, 0, -0.4], [0, 0.3, 0.1]]),
    # Either side of the Taylor-series switch at θ² = 1e-2.
    "series_edge": np.array([[0.0999, 0, 0], [0.1001, 0, 0], [0, 0.07, 0.0707], [0, 0.0708, 0.0707]]),
}


@pytest.mark.parametrize("name", CASES)
def test_position_jacobian_matches_central_differences(name):
    gamma = CASES[name]
    analytic = ChainState(gamma, L_SEG, P0, R0).flat_jacobian()
    numeric = finite_difference_jacobian(gamma)
    scale = np.abs(numeric).max()
    assert np.abs(analytic - numeric).max() <= 1e-6 * scale


def test_exponential_matches_scipy_and_is_continuous_at_zero():
    gamma = np.vstack([rng.normal(size=(20, 3)), [[1e-9, 0, 0], [0, 0, 0], [0.0999, 0, 0]]])
    expected = Rotation.from_rotvec(gamma).as_matrix()
    assert np.abs(so3_exp(gamma) - expected).max() < 1e-14


@pytest.mark.parametrize("gamma", [[0.3, -0.2, 0.5], [0.05, 0.02, 0.0], [0.0, 0.0, 0.0],
                                   [0.0, 1.2, 0.0]])
def test_chord_is_the_exact_arc_integral(gamma):
    """p_i - p_{i-1} = ∫_0^l R_{i-1} exp([γ s/l]^) e3 ds: the arc, not the end tangent."""
    gamma = np.array(gamma, float)
    integral, _ = quad_vec(lambda s: Rotation.from_rotvec(gamma * s).as_matrix()[:, 2], 0, 1,
                           epsabs=1e-14)
    c, _ = chord(gamma)
    assert np.abs(c - integral).max() < 1e-12


def test_constant_curvature_chain_closes_a_circle():
    """Eight segments of 45° each about the same axis make a closed circle."""
    gamma = np.tile([0.0, np.pi / 4, 0.0], (8, 1))
    chain = ChainState(gamma, L_SEG, P0, R0)
    assert np.linalg.norm(chain.p_W[-1] - P0) < 1e-15
    assert np.abs(chain.R_W[-1] - R0).max() < 1e-14
    radius = 8 * L_SEG / (2 * np.pi)
    centre = P0 + radius * R0[:, 0]
    assert np.allclose(np.linalg.norm(chain.p_W - centre, axis=1), radius, atol=1e-15)


def test_base_rotation_frame():
    R = base_rotation([0, 0, 2.0], [1.0, 1.0, 0.0])
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 2], [0, 0, 1]) and np.allclose(R[:, 0], [1, 1, 0] / np.sqrt(2))
