"""Vessel surface meshes in: read STL / OBJ / PLY, check units, validate, repair what is safe.

A lumen mesh must be one closed, 2-manifold, consistently wound surface. Two defects are
repaired because the repair cannot change the shape: duplicate vertices (STL stores every
triangle's corners separately; OBJ exporters split vertices along normal/UV seams) are
merged, and a surface wound inward (negative signed volume, common in segmentations) is
flipped. Anything else is refused with a message naming the defect and the fix, since
guessing (hole filling, dropping components) changes the anatomy the plan is checked on.
"""

import dataclasses
import hashlib
import warnings
from pathlib import Path

import numpy as np
import trimesh

from drake_cath.core.errors import AnatomyError, ConfigError, DrakeCathWarning

MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
SUPPORTED = (".stl", ".obj", ".ply", ".vtp", ".vtk")
# Largest bounding-box side of an adult aortic arch segmentation (a few cm of arch) up to a
# whole arterial tree (~1.8 m): outside this the declared units are almost surely wrong.
PLAUSIBLE_EXTENT_MM = (20.0, 2500.0)


class AnatomyWarning(DrakeCathWarning):
    """A repaired or suspicious anatomy input; the message names what was done or the fix."""


@dataclasses.dataclass
class MeshReport:
    path: str
    units: str
    triangles: int
    watertight: bool
    winding: str  # "outward" | "inward (fixed)"
    volume_mm3: float
    bbox_mm: list[list[float]]
    merged_vertices: int = 0
    repairs: list[str] = dataclasses.field(default_factory=list)
    warnings: list[str] = dataclasses.field(default_factory=list)


def file_digest(path: Path, algorithm: str) -> str:
    h = hashlib.new(algorithm)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _warn(report: MeshReport, message: str):
    report.warnings.append(message)
    warnings.warn(message, AnatomyWarning, stacklevel=3)


def read_triangles(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n,3) and faces (m,3) exactly as stored in the file, or a one-line error."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED:
        raise AnatomyError(f"{path}: unsupported mesh format '{suffix}'; export the vessel "
                           f"surface as STL, OBJ, PLY or VTP.")
    if not path.is_file():
        raise AnatomyError(f"mesh file not found: {path}; fix the 'mesh' path in the anatomy "
                           f"YAML (it is relative to the YAML file).")
    if path.stat().st_size == 0:
        raise AnatomyError(f"{path} is empty (0 bytes); export the segmentation again as a "
                           f"surface mesh (STL, OBJ or PLY).")
    try:
        if suffix in (".vtp", ".vtk"):
            vertices, faces = _read_vtk(path)
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                loaded = trimesh.load(str(path), force="mesh", process=False)
            vertices = np.asarray(loaded.vertices, float)
            faces = np.asarray(loaded.faces, np.int64)
    except Exception as e:  # noqa: BLE001 - any parser failure means "not a mesh"
        # An ImportError here is trimesh guessing a text encoding for binary junk.
        detail = ("unrecognised content" if isinstance(e, ImportError) or not str(e)
                  else f"{type(e).__name__}: {str(e).splitlines()[0]}")
        raise AnatomyError(f"{path} is not a readable {suffix[1:].upper()} mesh ({detail}); "
                           f"export the vessel surface again as STL, OBJ or PLY.") from None
    if len(faces) == 0 or faces.ndim != 2 or faces.shape[1] != 3:
        raise AnatomyError(f"{path} holds no triangles; it is not a surface mesh. Export the "
                           f"vessel segmentation as a closed triangle surface (STL, OBJ, PLY).")
    if not np.all(np.isfinite(vertices)) or faces.max() >= len(vertices) or faces.min() < 0:
        raise AnatomyError(f"{path} has non-finite vertices or out-of-range face indices; "
                           f"the file is corrupt: export it again.")
    return vertices, faces


def _read_vtk(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A VTK PolyData file (.vtp XML or legacy .vtk, as 3D Slicer saves models), triangulated."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    reader = vtk.vtkXMLPolyDataReader() if path.suffix.lower() == ".vtp" else \
        vtk.vtkPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    triangles = vtk.vtkTriangleFilter()
    triangles.SetInputConnection(reader.GetOutputPort())
    triangles.Update()
    polydata = triangles.GetOutput()
    if polydata.GetPoints() is None or polydata.GetNumberOfPolys() == 0:
        raise ValueError("no polygons")
    vertices = vtk_to_numpy(polydata.GetPoints().GetData()).astype(float)
    faces = vtk_to_numpy(polydata.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return vertices, faces.astype(np.int64)


def check_units(report: MeshReport, extent_mm: float):
    lo, hi = PLAUSIBLE_EXTENT_MM
    if extent_mm < lo:
        guess = "m" if extent_mm * 1000.0 >= lo else "an unknown unit"
        _warn(report, f"{report.path}: largest bounding-box side is {extent_mm:.3g} mm with "
                      f"units '{report.units}', too small for an adult vessel tree "
                      f"({lo:g}-{hi:g} mm): the numbers look like {guess}; set 'units: m' "
                      f"in the anatomy YAML if the file is in metres.")
    elif extent_mm > hi:
        # An error, not a warning: the smooth field's grid over metres of vessels would not
        # fit in memory (VTK and the field builder abort with std::bad_alloc).
        raise AnatomyError(f"{report.path}: largest bounding-box side is {extent_mm:.3g} mm "
                           f"with units '{report.units}', too large for an adult vessel tree "
                           f"({lo:g}-{hi:g} mm): the numbers look like millimetres; set "
                           f"'units: mm' in the anatomy YAML.")


def validate_and_repair(vertices, faces, *, path: str, units: str) -> tuple[trimesh.Trimesh,
                                                                            MeshReport]:
    """Returns the mesh in millimetres, outward wound, with what was found and fixed."""
    if units not in MM_PER_UNIT:
        raise ConfigError(f"anatomy units '{units}' unknown; use one of {list(MM_PER_UNIT)}.")
    scale = MM_PER_UNIT[units]
    mesh = trimesh.Trimesh(vertices * scale, faces, process=False, validate=False)
    n_before = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    bounds = mesh.bounds
    report = MeshReport(path=path, units=units, triangles=len(mesh.faces), watertight=False,
                        winding="outward", volume_mm3=0.0, bbox_mm=bounds.tolist(),
                        merged_vertices=n_before - len(mesh.vertices))
    if report.merged_vertices:
        report.repairs.append(f"merged {report.merged_vertices} duplicate vertices")
    check_units(report, float(np.max(bounds[1] - bounds[0])))

    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    non_manifold = int(np.sum(counts > 2))
    if non_manifold:
        raise AnatomyError(f"{path}: {non_manifold} non-manifold edges (shared by more than "
                           f"two triangles); remesh the segmentation (e.g. Slicer Surface "
                           f"Toolbox 'Remesh', MeshLab 'Repair non-manifold edges').")
    boundary = int(np.sum(counts == 1))
    if boundary:
        raise AnatomyError(f"{path}: the mesh is open (not watertight): {boundary} boundary "
                           f"edges; cap the vessel ends and fill holes (Slicer Surface Toolbox "
                           f"'Fill holes', MeshLab 'Close holes') and export again.")
    report.watertight = True
    if not mesh.is_winding_consistent:
        raise AnatomyError(f"{path}: triangle winding is inconsistent (neighbouring triangles "
                           f"face opposite ways); re-orient the faces coherently (MeshLab "
                           f"'Re-Orient all faces coherently', Blender 'Recalculate Outside').")
    labels = trimesh.graph.connected_components(mesh.face_adjacency,
                                                nodes=np.arange(len(mesh.faces)))
    if len(labels) > 1:
        sizes = sorted((len(c) for c in labels), reverse=True)
        raise AnatomyError(f"{path}: {len(labels)} disjoint components (triangles: "
                           f"{', '.join(map(str, sizes[:4]))}{', ...' if len(sizes) > 4 else ''}"
                           f"); keep only the connected vessel tree (Slicer Segment Editor "
                           f"'Islands: keep largest island') and export again.")
    volume = float(mesh.volume)
    if volume < 0:
        mesh.invert()
        report.winding = "inward (fixed)"
        report.repairs.append(f"triangles wound inward (signed volume {volume:.6g} mm³): "
                              f"flipped to outward")
        _warn(report, f"{path}: triangles wind inward (signed volume {volume:.6g} mm³); "
                      f"flipped them to outward. Nothing to do, but export with outward "
                      f"normals to silence this.")
    report.volume_mm3 = abs(volume)
    return mesh, report


def load_mesh(path, units: str = "mm") -> tuple[trimesh.Trimesh, MeshReport]:
    """Reads, validates and repairs a vessel surface; the mesh returned is in millimetres."""
    vertices, faces = read_triangles(Path(path))
    return validate_and_repair(vertices, faces, path=str(path), units=units)


def mesh_digest(mesh: trimesh.Trimesh) -> str:
    """Hash of the repaired geometry (what the smooth field is built from)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, "<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, "<i8").tobytes())
    return h.hexdigest()
