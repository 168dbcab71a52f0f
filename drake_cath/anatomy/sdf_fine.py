"""The fine level of the smooth signed distance: a finer B-spline correction at facet creases.

Where two facets meet at an angle, the exact distance has a kink (a jump Δn in its gradient)
on the medial sheet of their edge, and the coarse spline of spacing h misses it by up to
KINK_ERROR_PER_JUMP · |Δn| · h. On a coarse mesh (the stEVE tree: ~7 mm facets, up to 115°
between them near the ostia) that is twice the accuracy target, but only in thin sheets, so
refining everywhere would cost ~10x the memory. Instead:

- Kink model: from the coarse samples alone, each cell's |Δn|·h is estimated by the
  stencil (-1, 3, -2, -2, 3, -1) along each axis, which returns the slope jump of a kink
  between its two middle nodes for any kink position and cancels the smooth part up to
  cubics; the three axes combine as a vector norm (a sheet's gradient jump is normal to it).
- Refinement: tiles of TILE_CELLS³ coarse cells whose predicted error (times SAFETY) is
  above the tolerance, plus one tile around them, get a correction spline of spacing h/r,
  with r = ceil(SAFETY · largest predicted error / tolerance) (at most MAX_RATIO).
- The correction is the quasi-interpolant of (exact - coarse spline) on the fine nodes,
  with every control point whose support leaves the refined tiles set to zero. It is thus
  one B-spline on the global fine grid, identically zero outside the refined tiles, and
  coarse + correction stays C² everywhere; each control point depends on its node only,
  so tiles agree on the ones they share.
"""

import dataclasses
import functools
import itertools
import math

import numpy as np
from scipy import ndimage

from drake_cath.anatomy.compiled_field import tricubic
from drake_cath.core.units import MM

TARGET_ERROR_M = 0.05 * MM
# The tensor spline misses oblique and crossing creases by up to ~1.2x its 1D error (measured
# on the stEVE tree: 0.23 |Δn| h against 0.191 |Δn| h).
SAFETY = 1.2
MAX_RATIO = 3  # memory: a refined tile holds (2 r + 3)³ control points
TILE_CELLS = 2  # coarse cells per tile and axis (2 of the brick's 8)
_KINK_STENCIL = np.array([-1.0, 3.0, -2.0, -2.0, 3.0, -1.0])


@functools.cache
def kink_error_per_jump() -> float:
    """Largest error of the (-1, 8, -1)/6 quasi-interpolating cubic B-spline (spacing 1) of
    f(x) = |x - s| / 2 (slope jump 1), over the kink position s: ≈ 0.191."""
    def bspline(x):
        x = np.abs(x)
        return np.where(x < 1, (4 - 6 * x * x + 3 * x ** 3) / 6,
                        np.where(x < 2, (2 - x) ** 3 / 6, 0.0))
    nodes = np.arange(-8, 9)
    x = np.linspace(-3, 3, 3001)
    worst = 0.0
    for s in np.linspace(0.0, 1.0, 33)[:-1]:
        f = 0.5 * np.abs(nodes - s)
        c = (8 * f[1:-1] - f[:-2] - f[2:]) / 6
        spline = c @ bspline(x[None, :] - nodes[1:-1, None])
        worst = max(worst, float(np.max(np.abs(spline - 0.5 * np.abs(x - s)))))
    return worst


def kink_jump(samples: np.ndarray) -> np.ndarray:
    """samples (n, B+5, B+5, B+5) at brick nodes -2..B+2 -> (n, B, B, B): |Δn|·h per cell."""
    B = samples.shape[1] - 5
    total = np.zeros((len(samples), B, B, B))
    for axis in (1, 2, 3):
        K = sum(w * np.take(samples, np.arange(k, k + B), axis=axis)
                for k, w in enumerate(_KINK_STENCIL))
        for other in (1, 2, 3):
            if other != axis:  # the cell's four grid lines along `axis`
                K = np.take(np.abs(K), np.arange(2, B + 3), axis=other)
                K = np.maximum(np.take(K, np.arange(B), axis=other),
                               np.take(K, np.arange(1, B + 1), axis=other))
        total += K * K
    return np.sqrt(total)


@dataclasses.dataclass
class FineLevel:
    ratio: int  # fine cells per coarse cell and axis
    tile: int  # coarse cells per tile and axis
    tile_index: np.ndarray  # (active bricks, B/tile, B/tile, B/tile) int32, -1 = coarse only
    coeffs: np.ndarray  # (tiles, S, S, S) float32, S = tile * ratio + 3
    queries: int = 0

    def __post_init__(self):
        self.ratio, self.tile = int(self.ratio), int(self.tile)
        self.tile_index = np.ascontiguousarray(self.tile_index, np.int32)
        self.coeffs = np.ascontiguousarray(self.coeffs, np.float32)
        self.size = self.tile * self.ratio + 3
        self.strides = np.array([self.size ** 2, self.size, 1])

    @classmethod
    def empty(cls, active_bricks: int, brick: int) -> "FineLevel":
        return cls(1, TILE_CELLS, np.full((0, 1, 1, 1), -1), np.zeros((0, 5, 5, 5)))


def _tile_ids(field, tile_index, tiles, per_brick):
    """Global tile coordinates (n, 3) -> their fine tile ids, -1 where there is none."""
    brick = tiles // per_brick
    inside = np.all((brick >= 0) & (brick < field.num_bricks), axis=1)
    out = np.full(len(tiles), -1, np.int64)
    b = field.brick_index[tuple(brick[inside].T)]
    ok = b >= 0
    local = (tiles[inside][ok] % per_brick).T
    found = np.full(inside.sum(), -1, np.int64)
    found[ok] = tile_index[b[ok], local[0], local[1], local[2]]
    out[inside] = found
    return out


def _coarse_at(field, u):
    """The coarse spline at grid coordinates u (n, 3). A point on the face of an inactive
    brick is evaluated in the active cell on the other side (t = 1), so the value depends
    on the point only."""
    cell = np.floor(u).astype(np.int64)
    t = u - cell

    def ids_of(cell):
        brick = cell // field.brick
        inside = np.all((brick >= 0) & (brick < field.num_bricks), axis=1)
        ids = np.full(len(cell), -1, np.int64)
        ids[inside] = field.brick_index[tuple(brick[inside].T)]
        return ids

    ids = ids_of(cell)
    bad = ids < 0
    if bad.any():
        on_face = t[bad] == 0.0
        cell[bad] -= on_face
        t[bad] += on_face
        ids[bad] = ids_of(cell[bad])
    ok = ids >= 0
    value = np.zeros(len(u))
    brick = cell[ok] // field.brick
    base = ids[ok] * field._strides[0] * (field.brick + 3) + (cell[ok] - brick * field.brick) \
        @ field._strides
    # The compiled kernel of the fast statics: the same spline, ~20x cheaper than numpy here.
    value[ok] = tricubic(field.coeffs.reshape(-1), base, field.brick + 3, t[ok], field.h,
                            False)[0]
    return value, ok


def _shifted_or(target, source, offset):
    """target |= source moved by `offset` tiles (no wrap-around)."""
    dst = tuple(slice(max(o, 0), n + min(o, 0)) for o, n in zip(offset, source.shape))
    src = tuple(slice(max(-o, 0), n - max(o, 0)) for o, n in zip(offset, source.shape))
    target[dst] |= source[src]


def _refined_tiles(needed_cells, all_tiles, grid, ratio, T):
    """Tiles holding a needed cell or within 3 fine cells of one: a needed cell's splines
    read control points up to 2 fine cells beyond it, whose supports reach 1 more."""
    n = len(needed_cells)
    refined = np.zeros(grid, bool)
    if T != 2 or ratio < 3:  # the margin is more than a cell: one tile all around
        per = needed_cells.shape[1] // T
        tile_needed = needed_cells.reshape(n, per, T, per, T, per, T).any(axis=(2, 4, 6))
        refined[tuple(all_tiles[tile_needed.reshape(-1)].T)] = True
        return ndimage.binary_dilation(refined, structure=np.ones((3, 3, 3), bool))
    # With 2 cells per tile, a cell touches the tiles across its own three outer faces.
    per = needed_cells.shape[1] // 2
    split = needed_cells.reshape(n, per, 2, per, 2, per, 2)
    for corner in itertools.product((0, 1), repeat=3):
        source = np.zeros(grid, bool)
        which = split[:, :, corner[0], :, corner[1], :, corner[2]].reshape(-1)
        source[tuple(all_tiles[which].T)] = True
        for step in itertools.product(*[(0, 2 * c - 1) for c in corner]):
            _shifted_or(refined, source, step)
    return refined


def quasi_interpolate(samples: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """Applies (-1, 8, -1)/6 along each axis; each output is one node shorter at both ends."""
    c = samples
    for axis in axes:
        n = c.shape[axis]
        lo = np.take(c, np.arange(0, n - 2), axis=axis)
        mid = np.take(c, np.arange(1, n - 1), axis=axis)
        hi = np.take(c, np.arange(2, n), axis=axis)
        c = (8.0 * mid - lo - hi) / 6.0
    return c


def fine_level(field, exact_distance, bricks, kink_error, tolerance, chunk) -> FineLevel:
    """The correction spline for the field's active `bricks` (n, 3), from the coarse cells'
    predicted errors `kink_error` (n, B, B, B) (m)."""
    B, T = field.brick, TILE_CELLS
    per_brick = B // T
    n = len(bricks)
    threshold = tolerance / SAFETY
    worst = float(kink_error.max(initial=0.0))
    if worst <= threshold:
        return FineLevel.empty(n, B)
    ratio = min(MAX_RATIO, math.ceil(worst / threshold))
    W = T * ratio  # fine cells per tile and axis

    grid = field.num_bricks * per_brick
    offsets = np.argwhere(np.ones((per_brick,) * 3, bool))
    all_tiles = (bricks[:, None, :] * per_brick + offsets[None]).reshape(-1, 3)
    refined = _refined_tiles(kink_error > threshold, all_tiles, grid, ratio, T)
    in_active = np.zeros(grid, bool)
    in_active[tuple(all_tiles.T)] = True
    refined &= in_active
    del in_active
    tiles = np.argwhere(refined)
    del refined
    m = len(tiles)
    tile_index = np.full((n, per_brick, per_brick, per_brick), -1, np.int32)
    local = (tiles % per_brick).T
    tile_index[field.brick_index[tuple((tiles // per_brick).T)], local[0], local[1],
               local[2]] = np.arange(m)
    steps = np.array(list(itertools.product((-1, 0, 1), repeat=3)))  # index 9 o0 + 3 o1 + o2
    neighbour = np.stack([_tile_ids(field, tile_index, tiles + o, per_brick) for o in steps],
                         axis=1)  # (m, 27)

    # A control point is kept where all cells of its support (nodes j-2..j+1) are refined:
    # per axis its support spans the tiles {-1, 0}, {0} or {0, 1} around its own.
    S = W + 3
    a = np.arange(S)
    kind = np.where(a < 3, 0, np.where(a < W, 1, 2))
    spans = ((-1, 0), (0,), (0, 1))
    keep_kind = np.ones((m, 3, 3, 3), bool)
    for k0, k1, k2 in itertools.product(range(3), repeat=3):
        for o in itertools.product(spans[k0], spans[k1], spans[k2]):
            step = 9 * (o[0] + 1) + 3 * (o[1] + 1) + o[2] + 1
            keep_kind[:, k0, k1, k2] &= neighbour[:, step] >= 0
    keep = keep_kind[:, kind[:, None, None], kind[None, :, None], kind[None, None, :]]

    # Residual of the coarse spline on the nodes 0..W of every tile, each node once.
    span = np.arange(W + 1)
    block = np.stack(np.meshgrid(span, span, span, indexing="ij"), axis=-1).reshape(-1, 3)
    dims = grid * W + 1
    keys = (np.ravel_multi_index((tiles * W).T, dims)[:, None]
            + np.ravel_multi_index(block.T, dims)[None, :]).reshape(-1)
    unique = np.unique(keys)  # (its inverse would cost twice the keys again)
    residual = np.empty(len(unique))
    for k in range(0, len(unique), chunk):  # bounded memory: (n, 3) arrays per chunk only
        j = np.stack(np.unravel_index(unique[k:k + chunk], dims), axis=1)
        exact = exact_distance(field.origin + j * (field.h / ratio))
        coarse, ok = _coarse_at(field, j / ratio)
        residual[k:k + chunk] = np.where(ok, exact - coarse, 0.0)
    queries = len(unique)
    V = np.zeros(len(keys) + (W + 1) ** 3)  # the last block (zeros) stands for no tile
    for k in range(0, len(keys), chunk):
        part = keys[k:k + chunk]
        V[k:k + len(part)] = residual[np.searchsorted(unique, part)]
    del keys, unique, residual

    # Nodes -2..W+2 of a tile come from its own block (0..W) or its neighbours' (per axis).
    q = np.arange(-2, W + 3)
    side = np.where(q < 0, -1, np.where(q > W, 1, 0))
    index = q - side * W
    which = (9 * (side[:, None, None] + 1) + 3 * (side[None, :, None] + 1)
             + side[None, None, :] + 1).reshape(-1)
    within = (index[:, None, None] * (W + 1) ** 2 + index[None, :, None] * (W + 1)
              + index[None, None, :]).reshape(-1)
    coeffs = np.empty((m, S, S, S), np.float32)
    for k in range(0, m, 2048):
        ids = neighbour[k:k + 2048][:, which]
        ids = np.where(ids >= 0, ids, m)
        samples = V[ids * (W + 1) ** 3 + within[None, :]].reshape(-1, W + 5, W + 5, W + 5)
        coeffs[k:k + 2048] = np.where(keep[k:k + 2048],
                                      quasi_interpolate(samples, axes=(1, 2, 3)), 0.0)
    return FineLevel(ratio, T, tile_index, coeffs, queries=queries)
