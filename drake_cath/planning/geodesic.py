"""Distance to the target along the lumen: the guided planner's heuristic.

The free space of the tool's centreline (points at least the tool's radius inside the wall,
outside every avoid region) is voxelised within the tool's reach of the introducer, and a
Dijkstra search over its 26-connected voxels from the target gives every voxel its
shortest-path length to the target through the vessels. Unlike the straight-line distance
this knows that the LSA is a dead end and that the LCCA is entered from the arch. The
26-neighbour metric overestimates a straight path by at most ~8 %, which a heuristic can bear.

The voxel size is a fraction of the target vessel's free radius, so a thin target branch is
still several voxels across. Exact distances cost ~10-20 µs per point, so they are taken on a
coarse grid first and, by the distance's 1-Lipschitz bound, only fine voxels that can be
inside are queried. The field is cached on disk, keyed by everything it depends on.
"""

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Callable, Optional

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from drake_cath.core.errors import PlanningError
from drake_cath.core.units import MM

VOXELS_PER_FREE_RADIUS = 2.0
SPACING_BOUNDS_M = (0.5 * MM, 2.0 * MM)
COARSE_FACTOR = 4
FORMAT_VERSION = 1


def _cache_dir() -> Path:
    root = os.environ.get("DRAKE_CATH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "drake_cath") / "geodesic"


class GeodesicField:
    """Shortest in-lumen path length to the target (m) at any point."""

    def __init__(self, centers_W: np.ndarray, distances_m: np.ndarray, spacing_m: float):
        self.centers_W = centers_W
        self.distances_m = distances_m
        self.spacing_m = spacing_m
        self._tree = cKDTree(centers_W)

    def __call__(self, p_W) -> np.ndarray:
        """Distance for each point (n,): the best of the nearby voxels' distance plus the
        straight hop to them; inf where no free voxel is near."""
        p_W = np.atleast_2d(p_W)
        hop, index = self._tree.query(p_W, k=8, distance_upper_bound=4 * self.spacing_m)
        valid = np.isfinite(hop)
        padded = np.append(self.distances_m, np.inf)
        total = np.where(valid, padded[np.minimum(index, len(self.distances_m))] + hop, np.inf)
        return total.min(axis=1)

    @classmethod
    def build(cls, exact_signed_distance: Callable, p_W_target, p_W_start, reach_m: float,
              clearance_m: float, bounds_W, avoid=(), spacing_m: Optional[float] = None,
              cache_key: Optional[str] = None, goal_region: Optional[Callable] = None,
              blocked: Optional[Callable] = None, region_key: str = "") -> "GeodesicField":
        """The field to the target point, or with `goal_region` (voxel centres (n, 3) ->
        bool) to the nearest free voxel of that region (0 inside it); `blocked` (the same
        signature) takes voxels out of the free space, as the avoid spheres are;
        `region_key` names both in the cache key."""
        p_W_target = np.asarray(p_W_target, float)
        if spacing_m is None:
            free = float(exact_signed_distance(p_W_target[None])[0]) - clearance_m
            spacing_m = float(np.clip(free / VOXELS_PER_FREE_RADIUS, *SPACING_BOUNDS_M))
        lo = np.maximum(np.asarray(p_W_start) - reach_m, np.asarray(bounds_W[0]))
        hi = np.minimum(np.asarray(p_W_start) + reach_m, np.asarray(bounds_W[1]))
        lo = np.minimum(lo, p_W_target - 2 * spacing_m)
        hi = np.maximum(hi, p_W_target + 2 * spacing_m)
        path = None
        if cache_key is not None:
            key = json.dumps([FORMAT_VERSION, cache_key, np.round(p_W_target / MM, 4).tolist(),
                              np.round(np.asarray(p_W_start) / MM, 4).tolist(),
                              round(reach_m / MM, 4), round(clearance_m / MM, 5),
                              round(spacing_m / MM, 5),
                              [[a.name, np.round(np.asarray(a.center_W) / MM, 4).tolist(),
                                round(a.radius_m / MM, 4)] for a in avoid]]
                             + ([region_key] if region_key else []))
            path = _cache_dir() / (hashlib.sha256(key.encode()).hexdigest()[:24] + ".npz")
            if path.is_file():
                data = np.load(path)
                return cls(data["centers"], data["distances"], float(data["spacing"]))
        centers, distances = _solve(exact_signed_distance, p_W_target, lo, hi, spacing_m,
                                    clearance_m, avoid, goal_region, blocked)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(path.stem + f".{os.getpid()}.tmp.npz")
                np.savez(tmp, centers=centers, distances=distances, spacing=spacing_m)
                tmp.replace(path)
            except OSError:
                pass  # a read-only cache only costs time
        return cls(centers, distances, spacing_m)


def _free_voxels(exact_signed_distance, lo, hi, h, clearance_m, avoid, blocked=None):
    """Boolean grid of voxel centres that hold the tool's centreline, and the grid axes."""
    shape = np.maximum(np.ceil((hi - lo) / h).astype(int) + 1, 1)
    axes = [lo[k] + h * np.arange(shape[k]) for k in range(3)]
    # Coarse pass: a fine voxel within the coarse cell's half-diagonal of a coarse sample
    # whose distance is below -half_diagonal cannot be inside.
    H = COARSE_FACTOR * h
    coarse_shape = np.ceil((shape - 1) / COARSE_FACTOR).astype(int) + 1
    coarse_axes = [lo[k] + H * np.arange(coarse_shape[k]) for k in range(3)]
    cg = np.stack(np.meshgrid(*coarse_axes, indexing="ij"), axis=-1).reshape(-1, 3)
    coarse = exact_signed_distance(cg).reshape(coarse_shape)
    candidate_coarse = coarse > clearance_m - H * math.sqrt(3) / 2
    idx = np.stack(np.meshgrid(*[np.arange(s) for s in shape], indexing="ij"), axis=-1)
    nearest = np.minimum(np.rint(idx / COARSE_FACTOR).astype(int), coarse_shape - 1)
    candidate = candidate_coarse[nearest[..., 0], nearest[..., 1], nearest[..., 2]]
    free = np.zeros(shape, bool)
    cand_idx = np.argwhere(candidate)
    points = lo + h * cand_idx
    d = np.empty(len(points))
    for start in range(0, len(points), 200_000):
        d[start:start + 200_000] = exact_signed_distance(points[start:start + 200_000])
    inside = d >= clearance_m
    for region in avoid:
        inside &= np.linalg.norm(points - region.center_W, axis=1) >= region.radius_m
    if blocked is not None and inside.any():
        inside[inside] = ~blocked(points[inside])
    free[tuple(cand_idx[inside].T)] = True
    return free, axes


def _solve(exact_signed_distance, p_W_target, lo, hi, h, clearance_m, avoid,
           goal_region=None, blocked=None):
    free, _ = _free_voxels(exact_signed_distance, lo, hi, h, clearance_m, avoid, blocked)
    shape = free.shape
    flat = np.flatnonzero(free.ravel())
    number = -np.ones(free.size, int)
    number[flat] = np.arange(len(flat))
    coords = np.array(np.unravel_index(flat, shape)).T
    rows, cols, weights = [], [], []
    offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
               if (a, b, c) > (0, 0, 0)]
    for off in offsets:
        other = coords + off
        ok = np.all((other >= 0) & (other < shape), axis=1)
        j = np.full(len(coords), -1)
        j[ok] = number[np.ravel_multi_index(other[ok].T, shape)]
        both = j >= 0
        rows.append(np.flatnonzero(both))
        cols.append(j[both])
        weights.append(np.full(both.sum(), h * math.sqrt(sum(o * o for o in off))))
    graph = sparse.csr_matrix((np.concatenate(weights),
                               (np.concatenate(rows), np.concatenate(cols))),
                              shape=(len(flat), len(flat)))
    centers = lo + h * coords
    if goal_region is not None:
        sources = np.flatnonzero(goal_region(centers))
        if len(sources) == 0:
            raise PlanningError("no free voxel of the goal region holds the tool's centreline "
                                "(the branch is narrower than the tool, or blocked); choose "
                                "another goal depth or a thinner tool.")
        distances = csgraph.dijkstra(graph, directed=False, indices=sources, min_only=True)
        reachable = np.isfinite(distances)
        return centers[reachable], distances[reachable]
    source = int(np.argmin(np.linalg.norm(centers - p_W_target, axis=1)))
    distances = csgraph.dijkstra(graph, directed=False, indices=source)
    distances += np.linalg.norm(centers[source] - p_W_target)
    reachable = np.isfinite(distances)
    return centers[reachable], distances[reachable]
