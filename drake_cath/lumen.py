"""Lumens: where the tools may be. Each gives a signed distance to the vessel wall,
positive inside, and its gradient, for many points at once (SI units, world frame).

The mesh-based lumen of a real anatomy lives in drake_cath.anatomy; the analytic ones here
are for validation and tests.
"""

from typing import Protocol

import numpy as np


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
        v = np.atleast_2d(p_W) - self.center
        height = v @ self.normal
        in_plane = v - np.outer(height, self.normal)
        rho = np.linalg.norm(in_plane, axis=1)
        u = in_plane / np.maximum(rho, 1e-300)[:, None]
        # Offset from the nearest point of the centreline circle.
        w = v - self.bend_radius * u
        dist = np.linalg.norm(w, axis=1)
        grad = -w / np.maximum(dist, 1e-300)[:, None]
        return self.radius - dist, grad

    def signed_distance_hessian(self, p_W):
        """∇²d (n, 3, 3) = -[(I - ŵŵᵀ) - (R/ρ) e_φ e_φᵀ] / |w|, with w the offset from the
        nearest centreline point and e_φ the direction along the centreline."""
        v = np.atleast_2d(p_W) - self.center
        height = v @ self.normal
        in_plane = v - np.outer(height, self.normal)
        rho = np.maximum(np.linalg.norm(in_plane, axis=1), 1e-300)
        u = in_plane / rho[:, None]
        w = v - self.bend_radius * u
        dist = np.maximum(np.linalg.norm(w, axis=1), 1e-300)
        n = w / dist[:, None]
        e_phi = np.cross(self.normal, u)
        outer = lambda a: a[:, :, None] * a[:, None, :]  # noqa: E731
        H = np.eye(3) - outer(n) - (self.bend_radius / rho)[:, None, None] * outer(e_phi)
        return -H / dist[:, None, None]
