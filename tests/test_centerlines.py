"""Centrelines: 3D Slicer curves, VMTK on a voxel remesh, branch labels and radii, checked on
the generated arch (radii known by construction) and on the stEVE tree (reference table in
../shared/anatomy/README.md, measured with VMTK 1.5.2 on a 0.6 mm remesh)."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from drake_cath.anatomy import arch, centerlines, mesh_io
from drake_cath.anatomy.spec import (AnatomySpec, AvoidRegion, Branch, StartPose, Target,
                                     load_anatomy_spec)
from drake_cath.core.errors import AnatomyError

MODELS = Path(__file__).resolve().parents[1] / "models" / "anatomy"
STEVE = Path(__file__).resolve().parents[2] / "shared" / "anatomy" / "stEVE_dualdevicenav"
needs_steve = pytest.mark.skipif(not (STEVE / "vessel_architecture_collision.obj").is_file(),
                                 reason="../shared/anatomy/stEVE_dualdevicenav is absent")

# The README's reference landmarks (mesh frame, mm) and lumen radii.
STEVE_REFERENCE = {
    "descending_aorta": ((-325.01, 63.95, -79.36), 14.0),
    "LCCA": ((-418.55, 41.65, -20.71), 4.1),
    "LSA": ((-409.72, 49.77, -38.74), 4.0),
    "BCA": ((-405.89, 18.09, -16.98), 5.0),
    "aortic_arch": ((-389.63, 43.21, -32.52), 11.3),
}


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path / "cache"))


def write_curve(path, points, units="mm", system="LPS"):
    markup = {"type": "Curve", "coordinateSystem": system, "coordinateUnits": units,
              "controlPoints": [{"id": str(i), "position": list(p)} for i, p in enumerate(points)]}
    path.write_text(json.dumps({"markups": [markup]}))


def test_slicer_reader_names_units_and_flip(tmp_path):
    write_curve(tmp_path / "Centerline curve - LCCA.mrk.json", [(1, 2, 3), (4, 5, 6)])
    write_curve(tmp_path / "b.mrk.json", [(0.1, 0.2, 0.3), (0.1, 0.2, 0.4)], units="cm")
    curves = dict(centerlines.read_slicer_curves(tmp_path))
    assert set(curves) == {"Centerline curve - LCCA", "b"}
    np.testing.assert_allclose(curves["b"], [[1, 2, 3], [1, 2, 4]])
    flipped = dict(centerlines.read_slicer_curves(tmp_path, flip_lps_to_ras=True))
    np.testing.assert_allclose(flipped["Centerline curve - LCCA"], [[-1, -2, 3], [-4, -5, 6]])


def test_slicer_reader_refuses_non_markup_and_empty(tmp_path):
    (tmp_path / "x.mrk.json").write_text("solid not json")
    with pytest.raises(AnatomyError, match="not a 3D Slicer markups file"):
        centerlines.read_slicer_curves(tmp_path / "x.mrk.json")
    (tmp_path / "empty").mkdir()
    with pytest.raises(AnatomyError, match="no 3D Slicer"):
        centerlines.read_slicer_curves(tmp_path / "empty")


def test_inscribed_radius_recovers_an_off_axis_curve():
    g = arch.build_geometry(arch.params_for_type("I"))
    mesh = trimesh.load(MODELS / "arch_type1.obj")
    lcca = g.branches["LCCA"]
    j = g.ostium_index["LCCA"]
    axis = lcca.points_mm[j + 40:j + 160:10]
    tangent = np.gradient(axis, axis=0)
    offset = np.cross(tangent, [1.0, 0.0, 0.0])
    offset *= 1.5 / np.linalg.norm(offset, axis=1, keepdims=True)  # 1.5 mm off the axis
    off_axis = axis + offset
    plain = trimesh.proximity.closest_point(mesh, off_axis)[1]
    assert plain.max() < lcca.radii_mm[0] - 1.3  # the plain wall distance is ~2.25 mm
    radius = centerlines.inscribed_radius_mm(mesh, off_axis)
    np.testing.assert_allclose(radius, lcca.radii_mm[0], atol=0.1)


def test_vmtk_on_the_generated_arch_labels_branches_with_their_radii():
    spec = load_anatomy_spec(MODELS / "arch_type1.yaml")
    started = time.perf_counter()
    found = centerlines.branch_radii(spec, method="vmtk")
    first_run_s = time.perf_counter() - started
    by_name = {b["name"]: b for b in found}
    assert set(by_name) == {b.name for b in spec.branches}
    for branch in spec.branches:
        got = by_name[branch.name]
        assert got["offset_mm"] < 1.0, branch.name
        # The inscribed sphere touches the 0.6 mm remesh's ±0.15 mm ripples: slightly low.
        assert got["radius_mm"] == pytest.approx(branch.radius_mm, abs=0.25), branch.name
        if branch.name in ("BCA", "LCCA", "LSA"):
            assert got["centerline"] == branch.name
    started = time.perf_counter()
    assert centerlines.branch_radii(spec, method="vmtk") == found  # from the disk cache
    assert time.perf_counter() - started < 0.2 * first_run_s
    lines = centerlines.centerline_polylines(spec, method="vmtk")
    lcca = lines["LCCA"]
    assert np.linalg.norm(lcca[-1] - spec.target.point) < 6.0
    assert np.linalg.norm(lcca[0] - spec.start.point) < 15.0


def steve_spec(**overrides) -> AnatomySpec:
    ref = STEVE_REFERENCE
    fields = dict(
        name="stEVE", mesh="vessel_architecture_collision.obj", units="mm",
        base_dir=str(STEVE), centerlines="centerlines",
        start=StartPose(point=list(ref["descending_aorta"][0]),
                        direction=[-0.958, 0.052, -0.282]),
        target=Target(point=list(ref["LCCA"][0]), tolerance_mm=2.0, branch="LCCA"),
        avoid=[AvoidRegion("LSA", list(ref["LSA"][0]), 4.0),
               AvoidRegion("BCA", list(ref["BCA"][0]), 5.0)],
        branches=[Branch(name, list(point)) for name, (point, _) in ref.items()])
    fields.update(overrides)
    return AnatomySpec(**fields)


@needs_steve
def test_steve_slicer_points_are_in_the_mesh_frame_without_a_flip():
    mesh, _ = mesh_io.load_mesh(STEVE / "vessel_architecture_collision.obj", "mm")
    points = np.concatenate([p for _, p in centerlines.read_slicer_curves(STEVE / "centerlines")])
    assert mesh.contains(points).mean() > 0.9
    assert mesh.contains(points * [-1.0, -1.0, 1.0]).mean() == 0.0


@needs_steve
@pytest.mark.parametrize("method", ["slicer", "vmtk"])
def test_steve_branch_radii_match_the_reference(method):
    found = {b["name"]: b for b in centerlines.branch_radii(steve_spec(), method=method)}
    for name, (_, radius) in STEVE_REFERENCE.items():
        assert found[name]["radius_mm"] == pytest.approx(radius, abs=0.3), name
    if method == "slicer":
        assert found["LCCA"]["centerline"] == "Centerline curve - LCCA"
        assert found["descending_aorta"]["centerline"] == "Centerline curve (2)"
        # The vessel medial to the LSA is the left vertebral, not the LCCA.
        assert found["LSA"]["centerline"] != "Centerline curve - LVA"
