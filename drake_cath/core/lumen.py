"""Lumens: where the tools may be. Each gives a signed distance to the vessel wall,
positive inside, and its gradient, for many points at once (SI units, world frame).

The mesh-based lumen of a real anatomy lives in drake_cath.anatomy; the analytic ones here
are for validation and tests.
"""

from typing import Protocol

import numpy as np
from numba import njit


class Lumen(Protocol):
    def signed_distance(self, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p_W (n, 3) in m -> (d (n,) in m, positive inside; ∇d (n, 3))."""
        ...


class FreeSpace:
    """No walls: every point is far inside."""

    def signed_distance(self, p_W):
        p_W = np.atleast_2d(p_W)
        return np.full(len(p_W), 1e3), np.zeros_like(p_W)

    def signed_distance_hessian(self, p_W):
        """∇²d (n, 3, 3): zero."""
        return np.zeros((len(np.atleast_2d(p_W)), 3, 3))


class TubeLumen:
    """A straight circular tube of `radius` about the line through `origin` along `axis`."""

    def __init__(self, radius: float, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
        self.radius = float(radius)
        self.origin = np.asarray(origin, float)
        self.axis = np.asarray(axis, float) / np.linalg.norm(axis)

    def signed_distance(self, p_W):
        v = np.atleast_2d(p_W) - self.origin
        radial = v - np.outer(v @ self.axis, self.axis)
        rho = np.linalg.norm(radial, axis=1)
        grad = -radial / np.maximum(rho, 1e-300)[:, None]
        return self.radius - rho, grad

    def signed_distance_hessian(self, p_W):
        """∇²d (n, 3, 3) = -(I - a aᵀ - ρ̂ ρ̂ᵀ) / ρ (the wall's curvature across the axis)."""
        v = np.atleast_2d(p_W) - self.origin
        radial = v - np.outer(v @ self.axis, self.axis)
        rho = np.maximum(np.linalg.norm(radial, axis=1), 1e-300)
        u = radial / rho[:, None]
        across = np.eye(3) - np.outer(self.axis, self.axis) - u[:, :, None] * u[:, None, :]
        return -across / rho[:, None, None]


class TorusLumen:
    """A curved tube: a torus with centreline radius `bend_radius` in the plane through
    `center` normal to `normal`, and lumen radius `radius`."""

    def __init__(self, bend_radius: float, radius: float, center=(0.0, 0.0, 0.0),
                 normal=(0.0, 0.0, 1.0)):
        self.bend_radius = float(bend_radius)
        self.radius = float(radius)
        self.center = np.asarray(center, float)
        self.normal = np.asarray(normal, float) / np.linalg.norm(normal)

    def signed_distance(self, p_W):
        return _torus_distance(_points(p_W), self.center, self.normal, self.bend_radius,
                               self.radius)

    def signed_distance_hessian(self, p_W):
        """∇²d (n, 3, 3) = -[(I - ŵŵᵀ) - (R/ρ) e_φ e_φᵀ] / |w|, with w the offset from the
        nearest centreline point and e_φ the direction along the centreline."""
        return _torus_hessian(_points(p_W), self.center, self.normal, self.bend_radius)


# The torus is the statics' validation lumen (drake_cath.statics.validation) and a benchmark case.
# Compiled, a 40-point distance query costs ~10 µs and a Hessian ~5 µs, against numpy's ~27
# and ~87 µs: numpy's were about a third of a small SQP solve.

def _points(p_W) -> np.ndarray:
    return np.ascontiguousarray(np.atleast_2d(p_W), dtype=float)


@njit(cache=True)
def _torus_offset(p, center, normal, bend_radius):
    """(w, ρ, u): the offset from the nearest centreline point, the distance from the
    torus axis and the in-plane unit direction, of one point."""
    v = p - center
    in_plane = v - (v @ normal) * normal
    rho = max(np.sqrt(in_plane @ in_plane), 1e-300)
    u = in_plane / rho
    return v - bend_radius * u, rho, u


@njit(cache=True)
def _torus_distance(p_W, center, normal, bend_radius, radius):
    n = p_W.shape[0]
    d, grad = np.empty(n), np.empty((n, 3))
    for i in range(n):
        w, _, _ = _torus_offset(p_W[i], center, normal, bend_radius)
        dist = np.sqrt(w @ w)
        d[i] = radius - dist
        grad[i] = -w / max(dist, 1e-300)
    return d, grad


@njit(cache=True)
def _torus_hessian(p_W, center, normal, bend_radius):
    H = np.empty((p_W.shape[0], 3, 3))
    for i in range(p_W.shape[0]):
        w, rho, u = _torus_offset(p_W[i], center, normal, bend_radius)
        dist = max(np.sqrt(w @ w), 1e-300)
        n_hat = w / dist
        e_phi = np.cross(normal, u)
        for a in range(3):
            for b in range(3):
                across = (1.0 if a == b else 0.0) - n_hat[a] * n_hat[b] \
                    - bend_radius / rho * e_phi[a] * e_phi[b]
                H[i, a, b] = -across / dist
    return H
