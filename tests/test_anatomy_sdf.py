"""The smooth signed distance on a faceted tube: accuracy against the exact mesh distance,
gradient against finite differences, smoothness across bricks, the conservative value
beyond the grid, the disk cache and the anatomy pose / perturbation."""

import math

import numpy as np
import pytest
import trimesh
from pydrake.math import RigidTransform, RollPitchYaw

from drake_cath.anatomy import sdf
from drake_cath.anatomy.anatomy import BAND_M, load_anatomy
from drake_cath.core.units import MM

RADIUS_MM, HEIGHT_MM, SECTIONS = 5.0, 60.0, 48
APOTHEM_M = RADIUS_MM * math.cos(math.pi / SECTIONS) * MM
# 1 mm off the axis toward the middle of a facet (trimesh puts a vertex at angle 0): the exact
# distance there is APOTHEM - 1 mm. (On the axis itself, where all 48 facets meet, the
# distance has a cone-shaped kink that a spline rounds off; it is 5 mm from the wall.)
OFF_AXIS_M = 1 * MM * np.array([math.cos(math.pi / SECTIONS), math.sin(math.pi / SECTIONS), 0])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache" / "sdf"


def write_tube(tmp_path, pose="") -> str:
    trimesh.creation.cylinder(radius=RADIUS_MM, height=HEIGHT_MM,
                              sections=SECTIONS).export(tmp_path / "tube.obj")
    yaml = tmp_path / "tube.yaml"
    yaml.write_text(f"""name: tube
mesh: tube.obj
units: mm
{pose}
start:
  point: [0, 0, -20]
  direction: [0, 0, 1]
target:
  point: [0, 0, 20]
avoid:
  - name: side
    center: [2, 0, 0]
    radius_mm: 1.0
""")
    return str(yaml)


def wall_points(anatomy, n=4000, depth=3 * MM, seed=0):
    rng = np.random.default_rng(seed)
    p, face = trimesh.sample.sample_surface(anatomy.mesh_W, 2 * n, seed=seed)
    p = p + anatomy.mesh_W.face_normals[face] * rng.uniform(-depth, depth, len(p))[:, None]
    return p[np.abs(anatomy.exact_signed_distance(p)) <= depth][:n]


def finite_difference_gradient(fn, p, step=1e-7):
    return np.stack([(fn(p + step * e)[0] - fn(p - step * e)[0]) / (2 * step)
                     for e in np.eye(3)], axis=1)


def test_spacing_comes_from_the_anatomy(tmp_path, cache):
    anatomy = load_anatomy(write_tube(tmp_path))
    # The smallest landmark radius is the avoid centre's ~3 mm (2 mm off a 5 mm tube's axis,
    # toward a vertex of the 48-gon); the facets are fine, so a fraction of it sets the spacing.
    d_avoid = anatomy.landmark_distances_m()["avoid:side"]
    assert d_avoid == pytest.approx(APOTHEM_M - 2 * MM * math.cos(math.pi / SECTIONS), rel=1e-6)
    assert anatomy.field_spacing_m() == pytest.approx(d_avoid / 8, rel=1e-9)


def test_matches_the_exact_distance_near_the_wall(tmp_path, cache):
    anatomy = load_anatomy(write_tube(tmp_path))
    p = wall_points(anatomy, 6000)
    assert anatomy.lumen.covers(p).all()
    d, grad = anatomy.lumen.signed_distance(p)
    error = np.abs(d - anatomy.exact_signed_distance(p))
    # Along the tube the 48-gon's edges turn the normal by |Δn| = 0.13; the end caps' 90°
    # rims (|Δn| = √2) would be missed by ~0.19 √2 h = 0.1 mm at this spacing, so the fine
    # level refines the tiles there and the target holds everywhere.
    along = np.abs(p[:, 2]) <= 25 * MM
    assert along.sum() > 3000 and (~along).sum() > 500
    assert np.max(error) <= 0.05 * MM
    field = anatomy.field
    assert sdf.KINK_ERROR_PER_JUMP * math.sqrt(2) * field.h > 0.05 * MM
    assert field.fine.ratio > 1
    # Refined: the points within a cell of the rims (frame A is the world here), and next to
    # none of the gently bent 48-gon's edges.
    to_rim = np.hypot(np.hypot(p[:, 0], p[:, 1]) - RADIUS_MM * MM,
                      np.abs(p[:, 2]) - HEIGHT_MM / 2 * MM)
    refined = field.refined(p)
    assert refined[to_rim < field.h].mean() > 0.9
    assert refined[np.abs(p[:, 2]) < 20 * MM].mean() < 0.01
    assert np.max(np.abs(finite_difference_gradient(anatomy.lumen.signed_distance, p) - grad)) \
        <= 1e-6
    # Positive inside, and the gradient points away from the nearest facet.
    d_in, g_in = anatomy.lumen.signed_distance([OFF_AXIS_M, 3 * OFF_AXIS_M])
    assert d_in == pytest.approx([APOTHEM_M - 1 * MM, APOTHEM_M - 3 * MM], abs=0.01 * MM)
    # (within a spacing of the bisector kinks between facets, so only to ~0.5 %)
    assert g_in[1] == pytest.approx(-OFF_AXIS_M / MM, abs=1e-2)


def test_smooth_across_brick_boundaries(tmp_path, cache):
    field = load_anatomy(write_tube(tmp_path)).field
    # A plane where cells of two different bricks meet, inside the lumen near the wall.
    x_face = field.origin[0] + field.brick * field.h * np.ceil(
        (4 * MM - field.origin[0]) / (field.brick * field.h))
    if x_face > 4.9 * MM:
        x_face -= field.brick * field.h
    p = np.array([[x_face, 0.3 * MM, z] for z in np.linspace(-0.02, 0.02, 9)])
    below, above = p - [1e-11, 0, 0], p + [1e-11, 0, 0]
    assert (field.covers(below) & field.covers(above)).all()
    (d0, g0), (d1, g1) = field(below), field(above)
    # The points are 2e-11 m apart and |∇d| ≈ 1.
    assert np.max(np.abs(d1 - d0)) < 2.5e-11
    assert np.max(np.abs(g1 - g0)) < 1e-7


def test_smooth_across_fine_tile_boundaries(tmp_path, cache):
    """Where the fine correction starts and stops (planes between a refined tile and a
    coarse-only one), the field and its gradient stay continuous."""
    anatomy = load_anatomy(write_tube(tmp_path))
    field = anatomy.field
    tile = field.fine.tile * field.h
    rng = np.random.default_rng(5)
    p = wall_points(anatomy, 4000, seed=5)
    p = p[field.refined(p)][:400]
    axis = rng.integers(0, 3, len(p))
    # Move each point onto the nearest tile plane along a random axis.
    k = np.round((p[np.arange(len(p)), axis] - field.origin[axis]) / tile)
    p[np.arange(len(p)), axis] = field.origin[axis] + k * tile
    step = 1e-11 * np.eye(3)[axis]
    below, above = p - step, p + step
    keep = field.covers(below) & field.covers(above)
    switches = field.refined(below) != field.refined(above)
    assert switches[keep].sum() >= 20  # the test crosses the fine level's own boundary
    (d0, g0), (d1, g1) = field(below[keep]), field(above[keep])
    assert np.max(np.abs(d1 - d0)) < 2.5e-11
    assert np.max(np.abs(g1 - g0)) < 1e-6


def test_kink_model_reads_the_slope_jump():
    """The kink stencil returns |Δn| h for a crease crossing a cell and cancels cubics."""
    from drake_cath.anatomy import sdf_fine
    assert sdf.KINK_ERROR_PER_JUMP == pytest.approx(55 / 288, abs=1e-6)  # kink at mid-cell
    h, B = 0.3 * MM, 8
    node = np.arange(-2, B + 3) * h
    x, y, z = np.meshgrid(node, node, node, indexing="ij")
    crease = 3.4 * h  # inside cell 3 along x
    kink = 0.7 * np.abs(x - crease) + 0.2 * y  # slope jump 1.4
    jump = sdf_fine.kink_jump(kink[None])[0]
    assert jump[3] == pytest.approx(np.full((B, B), 1.4 * h), rel=1e-9)
    assert np.max(np.abs(jump[[0, 7]])) < 1e-15
    cubic = (x - 0.1 * MM) ** 3 / MM ** 2 - 4 * x * y * z / MM + z ** 2
    assert np.max(sdf_fine.kink_jump(cubic[None])) < 1e-15


def test_conservative_beyond_the_grid(tmp_path, cache):
    anatomy = load_anatomy(write_tube(tmp_path))
    field = anatomy.field
    # 10 mm outside the wall: no fine brick there (band 3.1 mm); far outside the box too.
    p = np.array([[15 * MM, 0, 0], [0, -15 * MM, 5 * MM], [0.5, 0, 0]])
    assert not field.covers(p).any()
    d, grad = anatomy.lumen.signed_distance(p)
    exact = anatomy.exact_signed_distance(p)
    assert np.all(d <= -BAND_M)
    assert np.all(d >= exact - 2 * MM)  # still a distance, not an arbitrary wall
    # The gradient pushes back toward the tube.
    assert grad[0, 0] < -0.5 and grad[1, 1] > 0.5
    assert grad[2] == pytest.approx([-1.0, 0.0, 0.0])
    assert d[2] < -0.4


def test_disk_cache_reuses_the_field(tmp_path, cache):
    yaml = write_tube(tmp_path)
    first = load_anatomy(yaml).field
    assert not first.stats.from_cache and len(list(cache.glob("*.npz"))) == 1
    assert load_anatomy(yaml).field is first  # kept in memory for this process
    sdf._IN_MEMORY.clear()
    second = load_anatomy(yaml).field
    assert second.stats.from_cache  # read back from disk
    p = np.random.default_rng(1).uniform(-6 * MM, 6 * MM, (500, 3))
    assert np.array_equal(first(p)[0], second(p)[0])
    # Another resolution is another entry.
    load_anatomy(yaml, spacing_m=0.5 * MM).field
    assert len(list(cache.glob("*.npz"))) == 2


def test_pose_and_perturbation(tmp_path, cache):
    pose = "X_WA:\n  translation: [10, 20, 30]\n  rpy_deg: [0, 0, 90]\n"
    yaml = write_tube(tmp_path, pose)
    nominal = load_anatomy(yaml)
    X_WA = RigidTransform(RollPitchYaw(0, 0, np.pi / 2), [0.01, 0.02, 0.03])
    assert np.allclose(nominal.p_WB, X_WA @ np.array([0, 0, -0.02]))
    assert np.allclose(nominal.R_WB[:, 2], [0, 0, 1])
    assert np.allclose(nominal.mesh_W.bounds.mean(axis=0), [0.01, 0.02, 0.03], atol=1e-9)
    field = nominal.field

    X_AAp = RigidTransform(RollPitchYaw(0.0, 0.02, 0.0), [1 * MM, 0.0, 0.0])
    moved = load_anatomy(yaml, X_AAp)
    # The tool base stays; the vessels (mesh, target, avoid) move by X_WA X_AAp.
    assert np.allclose(moved.p_WB, nominal.p_WB) and np.allclose(moved.R_WB, nominal.R_WB)
    X_WAp = X_WA @ X_AAp
    assert np.allclose(moved.p_W_target, X_WAp @ np.array([0, 0, 0.02]))
    assert np.allclose(moved.avoid[0].center_W, X_WAp @ np.array([0.002, 0, 0]))
    # Same field (points are moved into frame A instead of rebuilding).
    assert moved.field is field
    p_W = X_WAp @ OFF_AXIS_M
    d, grad = moved.lumen.signed_distance(p_W)
    assert d[0] == pytest.approx(APOTHEM_M - 1 * MM, abs=0.01 * MM)
    assert moved.exact_signed_distance(p_W)[0] == pytest.approx(APOTHEM_M - 1 * MM, rel=1e-6)
    # The gradient is rotated into the world: it points from the facet toward the axis.
    assert grad[0] == pytest.approx(-X_WAp.rotation().matrix() @ OFF_AXIS_M / MM, abs=1e-2)
    p = wall_points(moved, 1000)
    assert np.max(np.abs(moved.lumen.signed_distance(p)[0]
                         - moved.exact_signed_distance(p))) <= 0.05 * MM


def test_build_keeps_only_bricks_in_reach(tmp_path, cache):
    """A seed and a short reach store only the bricks along the lumen near the seed."""
    anatomy = load_anatomy(write_tube(tmp_path))
    lo, hi = anatomy.mesh_A.bounds
    exact = anatomy._exact_A
    full = sdf.SmoothSignedDistance.build(exact, lo - 0.004, hi + 0.004, 0.5 * MM, BAND_M)
    near = sdf.SmoothSignedDistance.build(exact, lo - 0.004, hi + 0.004, 0.5 * MM, BAND_M,
                                          seed=np.array([0, 0, -0.02]), reach=0.015)
    assert near.stats.active_bricks < 0.7 * full.stats.active_bricks
    reach_p = np.array([[0, 0, -0.02], [0.004, 0, -0.01], [0, 0, -0.006]])
    beyond = np.array([[0, 0, 0.02], [0.004, 0, 0.025]])
    assert near.covers(reach_p).all() and not near.covers(beyond).any()
    assert np.allclose(near(reach_p)[0], full(reach_p)[0], atol=1e-15)
    # The tools advance from the seed along its axis: 5 mm behind it nothing is stored.
    ahead = sdf.SmoothSignedDistance.build(exact, lo - 0.004, hi + 0.004, 0.5 * MM, BAND_M,
                                           seed=np.array([0, 0, -0.005]),
                                           seed_direction=[0, 0, 1], behind=0.005)
    z = np.linspace(-0.025, 0.025, 11)
    covered = ahead.covers(np.stack([np.full(11, 0.002), np.zeros(11), z], axis=1))
    assert covered[z >= -0.010].all() and not covered[z < -0.010 - 2 * 8 * 0.5 * MM].any()


def test_exact_distance_sign_near_edges_and_vertices(tmp_path, cache):
    """The pseudonormal sign agrees with libigl's winding-number sign everywhere, including
    next to edges and vertices (where a face normal alone gets it wrong)."""
    import igl
    anatomy = load_anatomy(write_tube(tmp_path))
    mesh = anatomy.mesh_A
    rng = np.random.default_rng(3)
    ends = mesh.vertices[mesh.edges_unique]
    t = rng.uniform(0, 1, (len(ends), 1))
    p = np.vstack([mesh.vertices[rng.integers(0, len(mesh.vertices), 3000)],
                   ends[:, 0] * (1 - t) + ends[:, 1] * t])
    p = p + rng.normal(0, 0.3 * MM, p.shape)
    reference = -igl.signed_distance(p, mesh.vertices, mesh.faces,
                                     igl.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]
    d = anatomy.exact_signed_distance(p)
    assert np.array_equal(np.sign(d), np.sign(reference))
    assert np.max(np.abs(d - reference)) < 1e-15
