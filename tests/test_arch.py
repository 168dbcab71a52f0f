"""The bundled parametric arches: clean meshes, the arch type measured on the mesh, branch
radii, landmarks inside the lumen, and the generator reproducing the committed files."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from drake_cath.anatomy import arch
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.errors import DrakeCathError

MODELS = Path(__file__).resolve().parents[1] / "models" / "anatomy"


@pytest.fixture(scope="module", params=arch.ARCH_TYPES)
def bundled(request):
    arch_type = request.param
    spec = load_anatomy_spec(MODELS / f"{arch.FILE_STEMS[arch_type]}.yaml")
    mesh = trimesh.load(spec.mesh_path(), process=True)
    geometry = arch.build_geometry(arch.params_for_type(arch_type))
    return arch_type, spec, mesh, geometry


def test_mesh_is_clean_small_and_hashed(bundled):
    _, spec, mesh, _ = bundled
    assert spec.units == "mm"
    assert hashlib.sha256(spec.mesh_path().read_bytes()).hexdigest() == spec.sha256
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward
    assert len(mesh.split(only_watertight=False)) == 1
    assert len(mesh.faces) <= 60_000
    assert spec.mesh_path().stat().st_size < 3e6


def test_type_measured_on_mesh(bundled):
    arch_type, _, mesh, geometry = bundled
    measured = arch.measure_on_mesh(mesh, geometry)
    expected = "I" if arch_type == "bovine" else arch_type
    assert measured["type"] == expected
    # Ray spacing along the centreline is 0.5 mm: the mouth's rims are found to ~1 mm.
    assert measured["bca_height_mm"] == pytest.approx(geometry.bca_origin_height_mm, abs=1.0)
    band = {"I": (0.0, 1.0), "II": (1.0, 2.0), "III": (2.0, 4.0)}[expected]
    assert band[0] + 0.2 < measured["ratio"] < band[1] - 0.2  # well inside its band


def test_branch_radii_match_requested(bundled):
    _, _, mesh, g = bundled
    # Marching cubes and decimation move the wall by a fraction of a voxel.
    tolerance = 0.1 * g.params.voxel_mm
    for name, tube in g.branches.items():
        j = g.ostium_index[name]
        samples = tube.points_mm[j + 32:len(tube.points_mm) - 40:8]  # 8 mm past the ostium
        distance = trimesh.proximity.closest_point(mesh, samples)[1]
        assert np.abs(distance - tube.radii_mm[0]).max() < tolerance, name
    s = g.aorta_s_mm
    straight = ((s > 10) & (s < g.params.ascending_length_mm - 5)) | (
        (s > s[g.arch_range[1]] + 5) & (s < s[-1] - 20))
    idx = np.flatnonzero(straight)[::20]
    distance = trimesh.proximity.closest_point(mesh, g.aorta.points_mm[idx])[1]
    assert np.abs(distance - g.aorta.radii_mm[idx]).max() < tolerance


def test_landmarks_inside_and_where_the_task_needs_them(bundled):
    _, spec, mesh, g = bundled
    lcca_r = g.params.lcca.radius_mm
    depth = trimesh.proximity.signed_distance(
        mesh, [spec.start.point, spec.target.point] + [a.center for a in spec.avoid])
    assert depth[0] > 10.0  # the start is on the descending aorta's axis
    assert depth[1] == pytest.approx(lcca_r, abs=0.1)  # the target is on the LCCA's axis
    for region, d in zip(spec.avoid, depth[2:]):
        assert d == pytest.approx(region.radius_mm - arch.AVOID_MARGIN_MM, abs=0.1), region.name
    assert spec.target.tolerance_mm == 2.0 and spec.target.branch == "LCCA"
    # Target 15-25 mm into the LCCA past its ostium, measured along its centreline.
    lcca = g.branches["LCCA"]
    j = g.ostium_index["LCCA"]
    k = int(np.argmin(np.linalg.norm(lcca.points_mm - spec.target.point, axis=1)))
    assert 15.0 <= np.sum(np.linalg.norm(np.diff(lcca.points_mm[j:k + 1], axis=0), axis=1)) <= 25.0
    assert np.linalg.norm(np.diff(lcca.points_mm[j:], axis=0), axis=1).sum() >= 40.0
    # Start at the base of the descending aorta, pointing up it: 45 mm below the LSA ostium,
    # or at the arch's foot (z = 0) where the ostium is higher (types II, III).
    lsa_ostium = g.branches["LSA"].points_mm[g.ostium_index["LSA"]]
    assert spec.start.point[2] == pytest.approx(min(lsa_ostium[2] - 45.0, 0.0), abs=1.0)
    assert np.dot(spec.start.direction, [0, 0, 1]) > 0.99
    assert abs(np.dot(spec.start.direction, spec.start.bend_reference)) < 1e-3
    # The straight descending aorta holds the introducer's 40 mm behind the start and the
    # tools' first mm; the aortic centreline from there on is lumen for 100 mm.
    line = np.asarray(spec.start.point) + np.outer(np.linspace(-40, 25, 14), spec.start.direction)
    assert mesh.contains(line).all()
    i_start = int(np.argmin(np.linalg.norm(g.aorta.points_mm - spec.start.point, axis=1)))
    path = g.aorta.points_mm[i_start - 400:i_start:20]  # 100 mm toward the arch
    assert g.aorta_s_mm[i_start] - g.aorta_s_mm[i_start - 400] == pytest.approx(100.0, abs=0.5)
    assert (trimesh.proximity.signed_distance(mesh, path) > 12.0).all()
    assert spec.start.point[2] - mesh.bounds[0, 2] > 100.0
    names = {b.name for b in spec.branches}
    assert {"BCA", "LCCA", "LSA", "ascending_aorta", "aortic_arch", "descending_aorta"} <= names


def test_generator_reproduces_the_committed_default_arch(tmp_path):
    summary = arch.generate("I", tmp_path / "arch_type1")
    committed = load_anatomy_spec(MODELS / "arch_type1.yaml")
    assert summary["triangles"] <= 60_000
    regenerated = load_anatomy_spec(tmp_path / "arch_type1.yaml")
    assert regenerated.sha256 == committed.sha256
    assert regenerated.target.point == committed.target.point


def test_generator_refuses_a_landmark_outside_the_lumen():
    g = arch.build_geometry(arch.params_for_type("I"))
    mesh = trimesh.load(MODELS / "arch_type1.obj")
    arch.check_landmarks_inside(g, mesh)
    g.landmarks["target"]["point"] = g.landmarks["target"]["point"] + [0.0, 0.0, 200.0]
    with pytest.raises(DrakeCathError, match="landmark 'target'"):
        arch.check_landmarks_inside(g, mesh)


def test_unknown_type_is_refused():
    with pytest.raises(DrakeCathError, match="unknown arch type"):
        arch.params_for_type("IV")
