"""The anatomy in Drake: SceneGraph roles, Drake's exact point query against libigl's,
and Meshcat."""

import math

import numpy as np
import pytest
import trimesh
from pydrake.geometry import Meshcat, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.anatomy.scene import DrakeExactDistance, obj_text
from drake_cath.core.units import MM


@pytest.fixture
def tube_anatomy(tmp_path, monkeypatch):
    monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path / "cache"))
    mesh = trimesh.creation.cylinder(radius=5.0, height=60.0, sections=32)
    mesh.invert()  # as segmentations often come: the loader flips it back
    mesh.export(tmp_path / "tube.stl")  # STL: SceneGraph gets an in-memory OBJ instead
    (tmp_path / "tube.yaml").write_text("""name: tube
mesh: tube.stl
units: mm
X_WA: {translation: [5, 0, 0], rpy_deg: [90, 0, 0]}
start: {point: [0, 0, -20], direction: [0, 0, 1]}
target: {point: [0, 0, 20]}
""")
    with pytest.warns(UserWarning, match="wind inward"):
        return load_anatomy(tmp_path / "tube.yaml")


def test_obj_text_round_trips(tube_anatomy, tmp_path):
    path = tmp_path / "round.obj"
    path.write_text(obj_text(tube_anatomy.mesh_A.vertices, tube_anatomy.mesh_A.faces))
    back = trimesh.load(path, process=False)
    assert np.allclose(back.vertices, tube_anatomy.mesh_A.vertices, atol=1e-12)
    assert np.array_equal(back.faces, tube_anatomy.mesh_A.faces)


def test_registered_with_proximity_and_illustration_roles(tube_anatomy):
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    source_id, geometry_id = tube_anatomy.register_in_scene_graph(scene_graph)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    assert inspector.GetProximityProperties(geometry_id) is not None
    assert inspector.GetIllustrationProperties(geometry_id) is not None
    assert inspector.NumGeometriesWithRole(Role.kProximity) == 1
    assert inspector.GetName(geometry_id) == "tube"
    # The pose X_WA (5 mm along x, 90° about x) puts the tube's axis along world -y.
    X_WG = inspector.GetPoseInFrame(geometry_id)
    assert np.allclose(X_WG.GetAsMatrix4(), tube_anatomy.X_WAp.GetAsMatrix4())
    # Drake's non-convex mesh query sees the true surface: inside, the polygon's apothem.
    results = query.ComputeSignedDistanceToPoint(np.array([5 * MM, 0, 0]), threshold=1.0)
    assert results[0].distance == pytest.approx(-5 * MM * math.cos(math.pi / 32), rel=1e-6)


def test_drake_and_libigl_exact_distances_agree(tube_anatomy):
    drake = DrakeExactDistance(tube_anatomy)
    p = RigidTransform([5 * MM, 0, 0]) @ np.random.default_rng(0).uniform(
        -0.012, 0.012, (300, 3)).T
    d_drake = drake(p.T)
    assert np.max(np.abs(d_drake - tube_anatomy.exact_signed_distance(p.T))) < 1e-12
    assert (d_drake > 0).any() and (d_drake < 0).any()


def test_shown_in_meshcat(tube_anatomy):
    meshcat = Meshcat()
    tube_anatomy.add_to_meshcat(meshcat, "vessels/tube")
    assert meshcat.HasPath("vessels/tube")
    html = meshcat.StaticHtml()
    # The scene (with the mesh) is embedded in the page.
    assert len(html) > len(Meshcat().StaticHtml()) + 5_000
