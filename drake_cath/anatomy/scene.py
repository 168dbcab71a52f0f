"""The anatomy in Drake: SceneGraph geometry (proximity + illustration), Meshcat, and Drake's
exact point-to-mesh signed distance.

SceneGraph and Meshcat refuse STL, so the checked, outward-wound mesh is handed over as an
OBJ written in memory. The mesh is registered in the anatomy frame A (metres) at pose X_WAp,
so a perturbed anatomy moves rigidly with the same geometry.
"""

import io

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (
    GeometryInstance,
    InMemoryMesh,
    MakePhongIllustrationProperties,
    Mesh,
    ProximityProperties,
    Rgba,
    SceneGraph,
)
from pydrake.systems.framework import DiagramBuilder


def obj_text(vertices: np.ndarray, faces: np.ndarray) -> str:
    out = io.StringIO()
    np.savetxt(out, vertices, fmt="v %.17g %.17g %.17g")
    np.savetxt(out, np.asarray(faces) + 1, fmt="f %d %d %d")
    return out.getvalue()


def anatomy_shape(anatomy, name: str | None = None) -> Mesh:
    """The anatomy mesh in frame A, metres, as a Drake Mesh backed by an in-memory OBJ."""
    name = name or anatomy.spec.name or "anatomy"
    data = obj_text(anatomy.mesh_A.vertices, anatomy.mesh_A.faces)
    return Mesh(InMemoryMesh(mesh_file=MemoryFile(data, ".obj", f"{name}.obj")))


def register_in_scene_graph(anatomy, scene_graph: SceneGraph, source_id=None,
                            name: str | None = None, rgba=(0.85, 0.25, 0.25, 0.35)):
    """Registers the vessels as anchored geometry with proximity and illustration roles.

    Returns (source_id, geometry_id)."""
    name = name or anatomy.spec.name or "anatomy"
    if source_id is None:
        source_id = scene_graph.RegisterSource(f"drake_cath_anatomy_{name}")
    instance = GeometryInstance(anatomy.X_WAp, anatomy_shape(anatomy, name), name)
    instance.set_proximity_properties(ProximityProperties())
    instance.set_illustration_properties(MakePhongIllustrationProperties(np.asarray(rgba)))
    geometry_id = scene_graph.RegisterAnchoredGeometry(source_id, instance)
    return source_id, geometry_id


def add_to_meshcat(anatomy, meshcat, path: str = "anatomy", rgba=(0.85, 0.25, 0.25, 0.35)):
    meshcat.SetObject(path, anatomy_shape(anatomy), Rgba(*rgba))
    meshcat.SetTransform(path, anatomy.X_WAp)


class DrakeExactDistance:
    """Drake's QueryObject::ComputeSignedDistanceToPoint on the anatomy (world frame, m,
    positive inside). One query per point: the reference the smooth field is measured against.

    Holds its diagram and context for its whole life: a QueryObject outliving them crashes.
    """

    def __init__(self, anatomy):
        builder = DiagramBuilder()
        self.scene_graph = builder.AddSystem(SceneGraph())
        register_in_scene_graph(anatomy, self.scene_graph)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        sg_context = self.scene_graph.GetMyContextFromRoot(self.context)
        self.query_object = self.scene_graph.get_query_output_port().Eval(sg_context)

    def __call__(self, p_W) -> np.ndarray:
        p_W = np.atleast_2d(np.asarray(p_W, float))
        d = np.empty(len(p_W))
        for i, p in enumerate(p_W):
            results = self.query_object.ComputeSignedDistanceToPoint(p, threshold=np.inf)
            d[i] = -results[0].distance if results else -np.inf
        return d
