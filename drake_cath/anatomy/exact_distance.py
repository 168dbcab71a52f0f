"""Exact signed distance to a closed triangle mesh (libigl AABB + pseudonormal sign)."""

import igl
import numpy as np


class IglExactDistance:
    """Exact signed distance to a closed, outward-wound triangle mesh (metres, positive inside).

    libigl's AABB tree gives the closest point; the sign comes from the angle-weighted
    pseudonormal of the closest feature (face, edge or vertex; Bærentzen & Aanæs 2005),
    which is exact for a watertight manifold. The tree is built once, so small batches
    (checking one solved shape) cost microseconds, not a tree build each.
    """

    def __init__(self, vertices, faces):
        self.V = np.ascontiguousarray(vertices, float)
        self.F = np.ascontiguousarray(faces, np.int64)
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)
        corners = self.V[self.F]  # (m, 3, 3)
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self.face_normal = normal / np.linalg.norm(normal, axis=1, keepdims=True)
        vertex_normal = np.zeros_like(self.V)
        for k in range(3):
            u = corners[:, (k + 1) % 3] - corners[:, k]
            w = corners[:, (k + 2) % 3] - corners[:, k]
            cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1)
                                                 * np.linalg.norm(w, axis=1))
            np.add.at(vertex_normal, self.F[:, k],
                      np.arccos(np.clip(cos, -1, 1))[:, None] * self.face_normal)
        self.vertex_normal = vertex_normal
        # Edge k of a face joins corners k and k+1; its pseudonormal sums both faces' normals.
        edges = np.sort(np.stack([self.F, np.roll(self.F, -1, axis=1)], axis=-1), axis=-1)
        _, inverse = np.unique(edges.reshape(-1, 2), axis=0, return_inverse=True)
        edge_normal = np.zeros((inverse.max() + 1, 3))
        np.add.at(edge_normal, inverse, np.repeat(self.face_normal, 3, axis=0))
        self.face_edge_normal = edge_normal[inverse].reshape(-1, 3, 3)

    def __call__(self, p):
        p = np.ascontiguousarray(np.atleast_2d(p), float)
        if len(p) == 0:
            return np.empty(0)
        squared, face, closest = self.tree.squared_distance(self.V, self.F, p)
        face = np.asarray(face, np.int64).ravel()
        a, b, c = (self.V[self.F[face, k]] for k in range(3))
        bary = _barycentric(np.asarray(closest), a, b, c)
        on = bary < 1e-9  # which corners' weights vanish: 0 -> face, 1 -> edge, 2 -> vertex
        normal = self.face_normal[face].copy()
        edge = on.sum(axis=1) == 1
        if edge.any():
            # The edge opposite corner j is edge (j + 1) % 3.
            k = (np.argmax(on[edge], axis=1) + 1) % 3
            normal[edge] = self.face_edge_normal[face[edge], k]
        vertex = on.sum(axis=1) >= 2
        if vertex.any():
            j = np.argmax(~on[vertex], axis=1)
            normal[vertex] = self.vertex_normal[self.F[face[vertex], j]]
        outside = np.einsum("ij,ij->i", p - closest, normal) > 0
        distance = np.sqrt(np.maximum(np.asarray(squared, float).ravel(), 0.0))
        return np.where(outside, -distance, distance)


def _barycentric(q, a, b, c):
    v0, v1, v2 = b - a, c - a, q - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    denominator = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / denominator
    w = (d00 * d21 - d01 * d20) / denominator
    return np.stack([1.0 - v - w, v, w], axis=1)


class ScreenedPenetration:
    """max(0, max_k r_k - d(p_k)) for an exact signed distance d (m, positive inside), asking
    d only where a bound cannot rule penetration out: the same number as asking it at every
    point, for ~1/8 of the queries on a plan's shapes (each point costs the AABB query
    ~30 µs, and most of a tool lies well inside the lumen).

    The signed distance to a closed surface is 1-Lipschitz, so d(p) ≥ d(q) - |p - q| for any
    point q whose distance is known. Each point queried becomes the anchor of its grid cell
    (`cell_m`); a later point whose anchor gives d(p) > r_k cannot penetrate: its r_k - d(p)
    is negative, and the maximum is taken with 0. Shapes of one plan revisit the same cells
    (a move shifts a tool by a segment or so)."""

    # Covers the rounding of d and of |p - q| (~1e-17 m) with room to spare.
    ROUNDING_M = 1e-12

    def __init__(self, signed_distance, cell_m: float = 1e-3):
        self.signed_distance = signed_distance
        self.cell_m = float(cell_m)
        self.anchors: dict = {}  # cell -> (q, d(q))

    def __call__(self, p, radius) -> float:
        p = np.asarray(p, float)
        radius = np.broadcast_to(np.asarray(radius, float), (len(p),))
        keys = [tuple(k) for k in np.floor(p / self.cell_m).astype(np.int64).tolist()]
        anchors = [self.anchors.get(key) for key in keys]
        known = np.array([a is not None for a in anchors], bool)
        ask = ~known
        if known.any():
            rows = np.flatnonzero(known)
            q = np.array([anchors[i][0] for i in rows])
            d_q = np.array([anchors[i][1] for i in rows])
            bound = d_q - np.linalg.norm(p[rows] - q, axis=1)
            ask[rows] = bound <= radius[rows] + self.ROUNDING_M
        rows = np.flatnonzero(ask)
        if len(rows) == 0:
            return 0.0
        d = np.asarray(self.signed_distance(p[rows]), float)
        for i, q_i, d_i in zip(rows.tolist(), p[rows].tolist(), d.tolist()):
            self.anchors[keys[i]] = (q_i, d_i)
        return float(max(0.0, np.max(radius[rows] - d)))
