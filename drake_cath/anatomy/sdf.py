"""Smooth signed distance to a vessel wall: a tricubic B-spline over a sparse narrow-band grid.

The exact distance to a triangle mesh is only C⁰ across the medial sheets that start at every
concave edge (inside a faceted tube: every longitudinal edge), which stalls gradient-based
solvers. This field is a cubic B-spline in each axis, so d and ∇d are continuous (C²
inside the grid) and cheap to evaluate for many points at once.

Construction (all in the anatomy frame A, metres, positive inside):
- The region the tools can reach (a box, minus what lies behind the start) is cut into
  bricks of `brick`³ cells of size h.
- The exact distance at each brick centre tells, by the 1-Lipschitz bound, which bricks can
  hold a point with d > -band; only those are stored ("active").
- In an active brick the exact distance is sampled at the nodes the brick's cells need,
  and turned into B-spline coefficients with the local quasi-interpolant
  c = (-f[i-1] + 8 f[i] - f[i+1]) / 6 per axis, which reproduces cubics (O(h⁴) error on
  smooth parts) without solving a global system across bricks. Neighbouring bricks compute
  identical coefficients on their shared nodes, so the field is seamless across bricks.
- Where that spline misses a facet crease by more than the tolerance (coarse meshes),
  a finer correction spline is added on small tiles (sdf_fine.py); the sum stays C².
- Elsewhere (an inactive brick, or outside the box) the value is a conservative negative
  number, min(coarse B-spline of the brick-centre distances, -band) minus the distance to the
  box, whose gradient points back toward the lumen.

The exact distance comes from libigl's AABB point-triangle query (exact_distance.py), which
measured ~30x faster per point than Drake's QueryObject query on the same mesh; both are exact.
"""

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from drake_cath.anatomy.exact_distance import IglExactDistance  # noqa: F401 (re-export)
from drake_cath.anatomy.sdf_fine import (
    TARGET_ERROR_M,
    FineLevel,
    fine_level,
    kink_error_per_jump,
    kink_jump,
    quasi_interpolate,
)

FORMAT_VERSION = 5
# A cubic B-spline misses a kink with slope jump |Δn| by up to this times |Δn| h (1D).
KINK_ERROR_PER_JUMP = kink_error_per_jump()

# Weights of a uniform cubic B-spline on its four control points, and their derivatives.


def _bspline_weights(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """t (n,) in [0, 1) -> weights (n, 4) and d/dt weights (n, 4)."""
    t2, t3 = t * t, t * t * t
    s = 1.0 - t
    w = np.stack([s * s * s, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], axis=1) / 6
    dw = np.stack([-s * s, 3 * t2 - 4 * t, -3 * t2 + 2 * t + 1, t2], axis=1) / 2
    return w, dw


_OFFSETS_CACHE: dict[tuple, np.ndarray] = {}


def _tricubic(coeffs_flat, base, strides, t, h):
    """Evaluates B-splines whose 4x4x4 control points start at flat index `base` (n,)."""
    key = tuple(int(s) for s in strides)
    offsets = _OFFSETS_CACHE.get(key)
    if offsets is None:
        a = np.arange(4)
        offsets = (a[:, None, None] * key[0] + a[None, :, None] * key[1]
                   + a[None, None, :] * key[2]).ravel()
        _OFFSETS_CACHE[key] = offsets
    n = len(base)
    c = coeffs_flat[base[:, None] + offsets[None, :]].astype(float).reshape(n, 16, 4)
    # Contract z, then y, then x, carrying each axis' weight and its derivative (index 0 / 1).
    X, Y, Z = (np.stack(_bspline_weights(t[:, k]), axis=-1) for k in range(3))  # (n, 4, 2)
    cz = (c @ Z).reshape(n, 4, 4, 2).transpose(0, 1, 3, 2)  # (n, a, kz, b)
    cyz = (cz @ Y[:, None]).reshape(n, 4, 4)  # (n, a, 2*kz + ky)
    r = X.transpose(0, 2, 1) @ cyz  # (n, kx, 2*kz + ky)
    value = r[:, 0, 0]
    grad = np.stack([r[:, 1, 0], r[:, 0, 1], r[:, 0, 2]], axis=1) / h
    return value, grad


def _tricubic_hessian(coeffs_flat, base, strides, t, h):
    """Second derivatives (n, 3, 3) of the B-splines of `_tricubic`."""
    key = tuple(int(s) for s in strides)
    a = np.arange(4)
    offsets = (a[:, None, None] * key[0] + a[None, :, None] * key[1]
               + a[None, None, :] * key[2]).ravel()
    n = len(base)
    c = coeffs_flat[base[:, None] + offsets[None, :]].astype(float).reshape(n, 4, 4, 4)
    weights = []
    for k in range(3):
        s = t[:, k]
        w, dw = _bspline_weights(s)
        ddw = np.stack([1.0 - s, 3 * s - 2, 1 - 3 * s, s], axis=1)
        weights.append((w, dw, ddw))
    H = np.empty((n, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            order = [0, 0, 0]
            order[i] += 1
            order[j] += 1
            wx, wy, wz = (weights[k][order[k]] for k in range(3))
            H[:, i, j] = H[:, j, i] = np.einsum("nabc,na,nb,nc->n", c, wx, wy, wz)
    return H / (h * h)


@dataclasses.dataclass
class FieldStats:
    build_s: float = 0.0
    exact_queries: int = 0
    active_bricks: int = 0
    total_bricks: int = 0
    spacing_m: float = 0.0
    band_m: float = 0.0
    fine_ratio: int = 1
    fine_tiles: int = 0
    fine_queries: int = 0
    predicted_max_error_m: float = 0.0  # the kink error model's bound after refinement
    from_cache: bool = False


class SmoothSignedDistance:
    """d(p_A) and ∇d(p_A) in the anatomy frame A (metres), positive inside the lumen."""

    def __init__(self, origin, spacing, brick, brick_index, coeffs, coarse_coeffs, band,
                 stats: FieldStats | None = None, fine: FineLevel | None = None):
        self.origin = np.asarray(origin, float)
        self.h = float(spacing)
        self.brick = int(brick)
        self.brick_index = np.asarray(brick_index, np.int32)  # (nbx, nby, nbz), -1 = inactive
        self.num_bricks = np.array(self.brick_index.shape)
        self.coeffs = np.ascontiguousarray(coeffs, np.float32)  # (active, S, S, S), S = brick+3
        self.coarse = np.ascontiguousarray(coarse_coeffs, float)  # (nbx+2, nby+2, nbz+2)
        self.band = float(band)
        self.box_lo = self.origin
        self.box_hi = self.origin + self.num_bricks * self.brick * self.h
        self.stats = stats or FieldStats()
        S = self.brick + 3
        self._strides = np.array([S * S, S, 1])
        self._coarse_strides = np.array(self.coarse.strides) // self.coarse.itemsize
        self.fine = fine if fine is not None else FineLevel.empty(len(self.coeffs), self.brick)
        # The fine correction as the compiled kernel reads it (see fine_lookup).
        self.fine_ratio = self.fine.ratio
        self.h_fine = self.h / self.fine.ratio
        self.fine_size = self.fine.size
        self.fine_flat = self.fine.coeffs.reshape(-1)

    def nbytes(self) -> int:
        return self.coeffs.nbytes + self.fine.coeffs.nbytes + self.fine.tile_index.nbytes

    def fine_lookup(self, u, cell, brick, ids):
        """For points at grid coordinates u = (p_A - origin) / h in coarse cell `cell` of
        brick `brick` (stored as `ids`, -1 = none): which carry a fine correction (mask),
        and its B-spline's first control point (flat index into fine_flat) and offset t."""
        f = self.fine
        mask = ids >= 0
        if f.ratio == 1 or not mask.any():
            return np.zeros(len(u), bool), np.empty(0, np.int64), np.empty((0, 3))
        local_tile = (cell[mask] - brick[mask] * self.brick) // f.tile
        tid = f.tile_index[ids[mask], local_tile[:, 0], local_tile[:, 1], local_tile[:, 2]]
        mask[mask] = tid >= 0
        tid = tid[tid >= 0].astype(np.int64)
        width = f.tile * f.ratio  # fine cells per tile and axis
        first = (brick[mask] * (self.brick // f.tile) + (cell[mask] - brick[mask] * self.brick)
                 // f.tile) * width
        uf = u[mask] * f.ratio
        fine_cell = np.clip(np.floor(uf).astype(np.int64), first, first + width - 1)
        S = f.size
        base = tid * S ** 3 + (fine_cell - first) @ np.array([S * S, S, 1])
        return mask, base, uf - fine_cell

    # -- evaluation ---------------------------------------------------------------------------
    def locate(self, p):
        """Grid coordinates u, cell and brick indices of points p (n, 3) in the anatomy frame,
        and each point's stored-brick id (-1 outside the narrow band)."""
        u = (p - self.origin) / self.h
        cell = np.floor(u).astype(np.int64)
        brick = cell // self.brick
        in_box = np.all((brick >= 0) & (brick < self.num_bricks), axis=1)
        ids = np.full(len(p), -1, np.int64)
        b = brick[in_box]
        ids[in_box] = self.brick_index[b[:, 0], b[:, 1], b[:, 2]]
        return u, cell, brick, ids

    def __call__(self, p_A) -> tuple[np.ndarray, np.ndarray]:
        p = np.atleast_2d(np.asarray(p_A, float))
        u, cell, brick, ids = self.locate(p)
        fine = ids >= 0
        d = np.empty(len(p))
        grad = np.empty_like(p)
        if fine.any():
            local = cell[fine] - brick[fine] * self.brick
            base = ids[fine] * self._strides[0] * (self.brick + 3) + local @ self._strides
            d[fine], grad[fine] = _tricubic(self.coeffs.reshape(-1), base, self._strides,
                                            u[fine] - cell[fine], self.h)
            m, fine_base, t = self.fine_lookup(u, cell, brick, ids)
            if m.any():
                df, gf = _tricubic(self.fine_flat, fine_base, self.fine.strides, t,
                                   self.h_fine)
                d[m] += df
                grad[m] += gf
        if (~fine).any():
            d[~fine], grad[~fine] = self._conservative(p[~fine])
        return d, grad

    def covers(self, p_A) -> np.ndarray:
        """True where the fine field (not the conservative fallback) answers."""
        brick = np.floor((np.atleast_2d(p_A) - self.origin) / (self.h * self.brick)).astype(int)
        inside = np.all((brick >= 0) & (brick < self.num_bricks), axis=1)
        out = np.zeros(len(brick), bool)
        b = brick[inside]
        out[inside] = self.brick_index[b[:, 0], b[:, 1], b[:, 2]] >= 0
        return out

    def refined(self, p_A) -> np.ndarray:
        """True where the fine correction level adds to the coarse spline."""
        return self.fine_lookup(*self.locate(np.atleast_2d(np.asarray(p_A, float))))[0]

    def _coarse_eval(self, p):
        H = self.brick * self.h
        # Coarse nodes sit at brick centres; control point k is node k-1.
        u = (p - self.origin) / H - 0.5
        u = np.clip(u, 0.0, self.num_bricks - 1 - 1e-9)  # build() makes num_bricks >= 2
        cell = np.floor(u).astype(np.int64)
        return _tricubic(self.coarse.reshape(-1), cell @ self._coarse_strides,
                         self._coarse_strides, u - cell, H)

    def _conservative(self, p):
        """Beyond the narrow band: never less negative than -band, pushed toward the lumen."""
        p_box = np.clip(p, self.box_lo, self.box_hi)
        d, grad = self._coarse_eval(p_box)
        d = np.minimum(d, -self.band)
        outside = p - p_box
        gap = np.linalg.norm(outside, axis=1)
        away = gap > 0
        grad[away] = -outside[away] / gap[away, None]
        return d - gap, grad

    def signed_distance(self, p_A):
        return self(p_A)

    def signed_distance_hessian(self, p_A) -> np.ndarray:
        """∇²d (n, 3, 3) of the fine field; zero where only the conservative fallback
        answers (outside the band, where a tool never rests)."""
        p = np.atleast_2d(np.asarray(p_A, float))
        u, cell, brick, ids = self.locate(p)
        fine = ids >= 0
        H = np.zeros((len(p), 3, 3))
        if fine.any():
            local = cell[fine] - brick[fine] * self.brick
            base = ids[fine] * self._strides[0] * (self.brick + 3) + local @ self._strides
            H[fine] = _tricubic_hessian(self.coeffs.reshape(-1), base, self._strides,
                                        u[fine] - cell[fine], self.h)
            m, fine_base, t = self.fine_lookup(u, cell, brick, ids)
            if m.any():
                H[m] += _tricubic_hessian(self.fine_flat, fine_base, self.fine.strides, t,
                                          self.h_fine)
        return H

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def build(cls, exact_distance, box_lo, box_hi, spacing, band, brick=8, seed=None,
              reach=np.inf, chunk=400_000, tolerance=TARGET_ERROR_M, seed_direction=None,
              behind=np.inf):
        """exact_distance: (n,3) m -> (n,) m positive inside. Box in frame A, metres.

        With a `seed` point (the tools' start), only bricks within `reach` of it along the
        lumen (plus the band around them) are stored: the rest of the box is out of reach.
        With a `seed_direction` (the insertion axis) too, neither are the bricks more than
        `behind` behind the seed: the tools advance from it.
        With a `tolerance`, the tiles whose kink error estimate exceeds it get a finer
        correction (see `_fine_level`); None keeps the single resolution.
        """
        start = time.perf_counter()
        h, B = float(spacing), int(brick)
        box_lo = np.asarray(box_lo, float)
        extent = np.asarray(box_hi, float) - box_lo
        nb = np.maximum(np.ceil(extent / (B * h)).astype(int), 2)
        H = B * h
        # Coarse samples at brick centres, padded by two on each side for the coarse spline.
        grids = [np.arange(-2, n + 2) for n in nb]
        J = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3)
        coarse_samples = _chunked(exact_distance, box_lo + (J + 0.5) * H, chunk)
        coarse_samples = coarse_samples.reshape([n + 4 for n in nb])
        queries = len(J)
        centre_d = coarse_samples[2:-2, 2:-2, 2:-2]
        half_diagonal = 0.5 * np.sqrt(3.0) * H
        active = centre_d > -(band + half_diagonal + 1e-12)
        if seed is not None:
            active &= _reachable(centre_d > -half_diagonal, box_lo, H, seed, reach, band)
            if seed_direction is not None and np.isfinite(behind):
                axis = np.asarray(seed_direction, float) / np.linalg.norm(seed_direction)
                centres = box_lo + (np.argwhere(np.ones(nb, bool)) + 0.5) * H
                ahead = (centres - np.asarray(seed, float)) @ axis >= -(behind + half_diagonal)
                active &= ahead.reshape(nb)
        brick_index = np.full(nb, -1, np.int32)
        brick_index[active] = np.arange(active.sum())
        # Sample nodes b*B-2 .. b*B+B+2 of every active brick, each distinct node once.
        bricks = np.argwhere(active)
        span = np.arange(-2, B + 3)
        local = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
        dims = nb * B + 6
        # The flat index is linear in the node: brick base + local offset. The distinct nodes
        # are marked in a bitmap (not np.unique: its sort and inverse cost ~4x the keys).
        brick_base = np.ravel_multi_index((bricks * B).T, dims)
        local_offset = np.ravel_multi_index((local + 2).T, dims)
        marked = np.zeros(int(np.prod(dims)), bool)
        for k in range(0, len(bricks), 2048):
            marked[(brick_base[k:k + 2048, None] + local_offset[None, :]).reshape(-1)] = True
        unique = np.flatnonzero(marked)
        del marked
        values = np.empty(len(unique))
        for k in range(0, len(unique), chunk):
            uq = np.stack(np.unravel_index(unique[k:k + chunk], dims), axis=1) - 2
            values[k:k + chunk] = exact_distance(box_lo + uq * h)
        queries += len(values)
        coeffs = np.empty((len(bricks), B + 3, B + 3, B + 3), np.float32)
        kink_error = np.empty((len(bricks), B, B, B), np.float32)
        for k in range(0, len(bricks), 2048):  # bounded memory: 2048 bricks at a time
            flat = (brick_base[k:k + 2048, None] + local_offset[None, :]).reshape(-1)
            samples = values[np.searchsorted(unique, flat)].reshape(-1, B + 5, B + 5, B + 5)
            coeffs[k:k + 2048] = quasi_interpolate(samples, axes=(1, 2, 3))
            # Only cells that can hold a point within the band of the wall need the target.
            corners = np.abs(samples[:, 2:B + 3, 2:B + 3, 2:B + 3])
            for axis in (1, 2, 3):
                corners = np.minimum(np.take(corners, np.arange(B), axis=axis),
                                     np.take(corners, np.arange(1, B + 1), axis=axis))
            near_wall = corners <= band + 0.5 * np.sqrt(3.0) * h  # 1-Lipschitz
            kink_error[k:k + 2048] = np.where(near_wall,
                                              KINK_ERROR_PER_JUMP * kink_jump(samples), 0.0)
        del unique, values
        coarse = quasi_interpolate(coarse_samples, axes=(0, 1, 2))
        field = cls(box_lo, h, B, brick_index, coeffs, coarse, band)
        fine_queries = 0
        if tolerance is not None and len(bricks):
            fine = fine_level(field, exact_distance, bricks, kink_error, tolerance, chunk)
            fine_queries = fine.queries
            field = cls(box_lo, h, B, brick_index, coeffs, coarse, band, fine=fine)
        field.stats = FieldStats(
            build_s=time.perf_counter() - start, exact_queries=queries + fine_queries,
            active_bricks=int(active.sum()), total_bricks=int(np.prod(nb)), spacing_m=h,
            band_m=float(band), fine_ratio=field.fine.ratio,
            fine_tiles=len(field.fine.coeffs), fine_queries=fine_queries,
            predicted_max_error_m=float(kink_error.max(initial=0.0)) / field.fine.ratio)
        return field

    # -- disk cache ---------------------------------------------------------------------------
    def save(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, origin=self.origin, spacing=self.h, brick=self.brick,
                 brick_index=self.brick_index, coeffs=self.coeffs, coarse=self.coarse,
                 band=self.band, stats=json.dumps(dataclasses.asdict(self.stats)),
                 fine_ratio=self.fine.ratio, fine_tile=self.fine.tile,
                 fine_tile_index=self.fine.tile_index, fine_coeffs=self.fine.coeffs)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path):
        with np.load(path) as z:
            stats = FieldStats(**json.loads(str(z["stats"])))
            stats.from_cache = True
            fine = FineLevel(int(z["fine_ratio"]), int(z["fine_tile"]), z["fine_tile_index"],
                             z["fine_coeffs"])
            return cls(z["origin"], float(z["spacing"]), int(z["brick"]), z["brick_index"],
                       z["coeffs"], z["coarse"], float(z["band"]), stats, fine)


def _reachable(lumen, box_lo, H, seed, reach, band):
    """Bricks within `reach` of `seed` along lumen bricks, dilated by the band."""
    cells = np.argwhere(lumen)
    reached = np.zeros(lumen.shape, bool)
    if len(cells) == 0:
        return reached
    seed_cell = np.floor((np.asarray(seed) - box_lo) / H).astype(int)
    start = int(np.argmin(np.linalg.norm(cells - seed_cell, axis=1)))
    number = np.full(lumen.shape, -1, np.int64)
    number[tuple(cells.T)] = np.arange(len(cells))
    rows, cols, lengths = [], [], []
    for step in np.argwhere(np.ones((3, 3, 3), bool)) - 1:
        if not step.any():
            continue
        other = cells + step
        ok = np.all((other >= 0) & (other < lumen.shape), axis=1)
        j = np.full(len(cells), -1)
        j[ok] = number[tuple(other[ok].T)]
        ok &= j >= 0
        rows.append(np.nonzero(ok)[0])
        cols.append(j[ok])
        lengths.append(np.full(ok.sum(), H * np.linalg.norm(step)))
    graph = coo_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(len(cells), len(cells))).tocsr()
    # Brick-centre paths overestimate the lumen path by at most a brick diagonal per corner.
    distance = dijkstra(graph, indices=start, limit=reach + 2 * np.sqrt(3) * H)
    reached[tuple(cells[np.isfinite(distance)].T)] = True
    dilation = int(np.ceil(band / H))
    return ndimage.binary_dilation(reached, structure=np.ones((3, 3, 3), bool),
                                   iterations=dilation)


def _chunked(fn, points, chunk):
    return np.concatenate([fn(points[i:i + chunk]) for i in range(0, len(points), chunk)]
                          or [np.empty(0)])


def cache_dir() -> Path:
    root = os.environ.get("DRAKE_CATH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "drake_cath") / "sdf"


def cache_key(mesh_sha256: str, frame: str, box_lo, box_hi, spacing, band, brick, seed,
              reach, tolerance=TARGET_ERROR_M, seed_direction=None, behind=np.inf) -> str:
    """The field depends on the mesh (as repaired, in frame A), the region and resolution."""
    def um(x):
        return np.round(np.asarray(x, float) * 1e6).astype(int).tolist()
    description = json.dumps({
        "format": FORMAT_VERSION, "mesh": mesh_sha256, "frame": frame,
        "box_lo_um": um(box_lo), "box_hi_um": um(box_hi), "spacing_nm": int(round(spacing * 1e9)),
        "band_um": um(band), "brick": int(brick),
        "seed_um": None if seed is None else um(seed),
        "reach_um": None if not np.isfinite(reach) else um(reach),
        "tolerance_nm": None if tolerance is None else int(round(tolerance * 1e9)),
        "seed_direction_micro": None if seed_direction is None else np.round(
            np.asarray(seed_direction, float) / np.linalg.norm(seed_direction) * 1e6
        ).astype(int).tolist(),
        "behind_um": None if not np.isfinite(behind) else um(behind)},
        sort_keys=True)
    return hashlib.sha256(description.encode()).hexdigest()[:32]


def cached_field(exact_distance, mesh_sha256, box_lo, box_hi, spacing, band, brick=8,
                 seed=None, reach=np.inf, frame="A", use_cache=True, rebuild=False,
                 tolerance=TARGET_ERROR_M, seed_direction=None,
                 behind=np.inf) -> SmoothSignedDistance:
    """Loads the field from the disk cache, or builds and stores it (`rebuild` forces a
    build and refreshes the cache)."""
    key = cache_key(mesh_sha256, frame, box_lo, box_hi, spacing, band, brick, seed, reach,
                    tolerance, seed_direction, behind)
    path = cache_dir() / f"{key}.npz"
    if use_cache and not rebuild:
        if (str(path), key) in _IN_MEMORY:
            return _IN_MEMORY[(str(path), key)]
        if path.is_file():
            try:
                return _remember((str(path), key), SmoothSignedDistance.load(path))
            except (OSError, ValueError, KeyError, EOFError):
                pass  # a truncated or stale file: rebuild it
    field = SmoothSignedDistance.build(exact_distance, box_lo, box_hi, spacing, band, brick,
                                       seed=seed, reach=reach, tolerance=tolerance,
                                       seed_direction=seed_direction, behind=behind)
    if use_cache:
        _remember((str(path), key), field)
        try:
            field.save(path)
        except OSError:
            pass  # a read-only cache only costs time
    return field


# Perturbed copies of one anatomy (a robustness study) share the field in a process too.
_IN_MEMORY: dict[tuple[str, str], SmoothSignedDistance] = {}
_IN_MEMORY_SIZE = 2


def _remember(key, field: SmoothSignedDistance) -> SmoothSignedDistance:
    _IN_MEMORY.pop(key, None)
    _IN_MEMORY[key] = field
    while len(_IN_MEMORY) > _IN_MEMORY_SIZE:
        _IN_MEMORY.pop(next(iter(_IN_MEMORY)))
    return field
