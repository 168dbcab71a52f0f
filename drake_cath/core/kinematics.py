"""Piecewise-constant-curvature chain: node poses and analytic Jacobians (pure numpy).

Segment i has a bending vector γ_i ∈ R³ (x, y bending; z torsion) in its own frame and
length l. With the paper's slips corrected (see docs/design.md):

    R_i = R_{i-1} exp([γ_i]^)
    p_i = p_{i-1} + l R_{i-1} J(γ_i) e3,   J(ω) = I + a(θ)[ω]^ + b(θ)[ω]^²,  θ = |ω|,

J the SO(3) left Jacobian, a = (1 - cos θ)/θ², b = (θ - sin θ)/θ³: the exact chord of a
constant-curvature arc (the paper's eq. 1 used the end tangent instead). Below θ² = 1e-2
a, b and their derivatives come from Taylor series, where the closed forms lose digits
(Drake's AngleAxis would give NaN derivatives at θ = 0).

Node 0 is the base; node k ends segment k (segments 0-indexed in arrays: segment s runs
from node s to node s+1).
"""

import numpy as np

_SERIES_BELOW = 1e-2  # θ²

# Coefficients in t = θ² of a, b and their t-derivatives, through t⁴.
_A = np.array([1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800])
_B = np.array([1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800])
_C = np.array([1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880])  # sin θ / θ


def _series(coefficients, t):
    value = np.polyval(coefficients[::-1], t)
    derivative = np.polyval((coefficients[1:] * np.arange(1, len(coefficients)))[::-1], t)
    return value, derivative


def _coefficients(t):
    """sin θ/θ, a, b and da/dt, db/dt at t = θ² (vectorised)."""
    small = t < _SERIES_BELOW
    ts = np.where(small, t, 0.0)
    tl = np.where(small, 1.0, t)
    theta = np.sqrt(tl)
    s, c = np.sin(theta), np.cos(theta)
    sinc_l = s / theta
    a_l = (1 - c) / tl
    b_l = (theta - s) / (tl * theta)
    # d/dt = (d/dθ) / (2θ)
    da_l = (s / tl - 2 * (1 - c) / (tl * theta)) / (2 * theta)
    db_l = ((1 - c) / (tl * theta) - 3 * (theta - s) / (tl * tl)) / (2 * theta)
    sinc_s, _ = _series(_C, ts)
    a_s, da_s = _series(_A, ts)
    b_s, db_s = _series(_B, ts)
    pick = lambda x_s, x_l: np.where(small, x_s, x_l)  # noqa: E731
    return pick(sinc_s, sinc_l), pick(a_s, a_l), pick(b_s, b_l), pick(da_s, da_l), pick(db_s, db_l)


def skew(v):
    v = np.asarray(v)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def so3_exp(gamma):
    """exp([γ]^) for γ (..., 3)."""
    t = np.sum(gamma * gamma, axis=-1)
    sinc, a, _, _, _ = _coefficients(t)
    W = skew(gamma)
    return np.eye(3) + sinc[..., None, None] * W + a[..., None, None] * (W @ W)


def left_jacobian(gamma):
    t = np.sum(gamma * gamma, axis=-1)
    _, a, b, _, _ = _coefficients(t)
    W = skew(gamma)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def chord(gamma):
    """c(γ) = J(γ) e3 (the unit-length chord in the segment's start frame) and dc/dγ (...,3,3).

    With ω × e3 = (ω_y, -ω_x, 0) and ω × (ω × e3) = ω_z ω - θ² e3:
    c = e3 + a (ω × e3) + b (ω_z ω - θ² e3).
    """
    g = np.asarray(gamma, float)
    t = np.sum(g * g, axis=-1)
    _, a, b, da, db = _coefficients(t)
    wx, wy, wz = g[..., 0], g[..., 1], g[..., 2]
    cross_e3 = np.stack([wy, -wx, np.zeros_like(wx)], axis=-1)
    e3 = np.array([0.0, 0.0, 1.0])
    double = wz[..., None] * g - t[..., None] * e3
    c = e3 + a[..., None] * cross_e3 + b[..., None] * double
    # d(cross_e3)/dω and d(double)/dω
    dcross = np.zeros(g.shape[:-1] + (3, 3))
    dcross[..., 0, 1], dcross[..., 1, 0] = 1.0, -1.0
    ddouble = wz[..., None, None] * np.eye(3) + np.einsum("...i,j->...ij", g, e3)
    ddouble = ddouble - 2 * np.einsum("i,...j->...ij", e3, g)
    D = (a[..., None, None] * dcross + b[..., None, None] * ddouble
         + 2 * np.einsum("...i,...j->...ij", cross_e3, da[..., None] * g)
         + 2 * np.einsum("...i,...j->...ij", double, db[..., None] * g))
    return c, D


class ChainState:
    """Node poses of one chain and, on request, the Jacobian of every node position."""

    def __init__(self, gamma, segment_length, p_WB, R_WB):
        self.gamma = np.asarray(gamma, float).reshape(-1, 3)
        self.l = float(segment_length)
        M = len(self.gamma)
        exps = so3_exp(self.gamma)
        self.c, self.D = chord(self.gamma)
        R = np.empty((M + 1, 3, 3))
        p = np.empty((M + 1, 3))
        R[0], p[0] = R_WB, p_WB
        for s in range(M):
            p[s + 1] = p[s] + self.l * (R[s] @ self.c[s])
            R[s + 1] = R[s] @ exps[s]
        self.R_W, self.p_W = R, p
        self._jacobian = None

    @property
    def num_segments(self) -> int:
        return len(self.gamma)

    def position_jacobian(self) -> np.ndarray:
        """∂p_k/∂γ_s as an array (M+1, 3, M, 3); zero for k ≤ s.

        dp_k/dγ_s = l R_s D_s - [p_k - p_{s+1}]^ R_s J_l(γ_s): the segment's own chord, plus
        the rigid rotation of everything distal to it about node s+1, whose world angular
        velocity per unit δγ_s is R_s J_l(γ_s).
        """
        if self._jacobian is None:
            M = self.num_segments
            Rs = self.R_W[:-1]
            A = self.l * Rs @ self.D  # (M,3,3)
            B = Rs @ left_jacobian(self.gamma)  # (M,3,3)
            lever = self.p_W[:, None, :] - self.p_W[None, 1:, :]  # (M+1, M, 3): p_k - p_{s+1}
            Jk = A[None] - skew(lever) @ B[None]  # (M+1, M, 3, 3)
            mask = np.arange(M + 1)[:, None] > np.arange(M)[None, :]
            Jk *= mask[:, :, None, None]
            self._jacobian = Jk.transpose(0, 2, 1, 3)  # (M+1, 3, M, 3)
        return self._jacobian

    def flat_jacobian(self) -> np.ndarray:
        """(M+1, 3, 3M): node position Jacobians against the flattened γ."""
        J = self.position_jacobian()
        return J.reshape(J.shape[0], 3, -1)


def unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def rotation_about_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def base_rotation(direction, bend_reference=None):
    """R_WB with z along the insertion direction and x toward the bend reference (made
    perpendicular); without one, x is the world axis least aligned with z, projected."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    if bend_reference is None:
        bend_reference = np.eye(3)[np.argmin(np.abs(z))]
    x = np.asarray(bend_reference, float) - z * np.dot(bend_reference, z)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("bend_reference is parallel to the insertion direction")
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])
