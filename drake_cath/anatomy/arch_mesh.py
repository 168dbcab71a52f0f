"""Watertight vessel surfaces from swept tubes: a smooth-union distance field on a grid,
meshed by marching cubes (scikit-image).

A tube is a densely sampled centreline with a radius per sample; its field is the distance
to the union of the spheres centred on the samples (so its ends are hemispherical caps and
it is closed by construction). Tubes are joined by a polynomial smooth minimum, which gives
each ostium a fillet of about `blend_mm` instead of a crease. All lengths are in mm: the
generator works in the units of the anatomy YAML.
"""

import dataclasses

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from skimage import measure

from drake_cath.core.errors import AnatomyError

# Tube samples closer than this leave scallops of depth spacing²/(8 r): < 0.01 mm here.
SAMPLE_SPACING_MM = 0.25


@dataclasses.dataclass
class Tube:
    name: str
    points_mm: np.ndarray  # (n, 3) centreline samples, ordered from the parent vessel outward
    radii_mm: np.ndarray  # (n,)


def resample_polyline(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Resamples a polyline at (about) `spacing` by arc length; returns points and arc lengths."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(s[-1] / spacing)) + 1, 2)
    s_new = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(s_new, s, points[:, k]) for k in range(3)], axis=1), s_new


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (C¹): equal to min(a, b) where |a - b| ≥ k."""
    h = np.clip(k - np.abs(a - b), 0.0, None) / k
    return np.minimum(a, b) - h * h * k / 4.0


def tube_distance(tube: Tube, p: np.ndarray, far: float) -> np.ndarray:
    """Distance (mm, positive outside) from points p to the tube, clamped at `far`."""
    tree = cKDTree(tube.points_mm)
    bound = float(tube.radii_mm.max()) + far
    dist, index = tree.query(p, distance_upper_bound=bound, workers=-1)
    d = np.full(len(p), far)
    hit = np.isfinite(dist)
    d[hit] = np.minimum(dist[hit] - tube.radii_mm[index[hit]], far)
    return d


def mesh_tubes(tubes: list[Tube], voxel_mm: float, blend_mm: float,
               max_faces: int | None = None) -> trimesh.Trimesh:
    """Meshes the smooth union of `tubes`: one closed, outward-wound surface in mm."""
    far = 2.0 * blend_mm + 3.0 * voxel_mm  # beyond this the smooth minimum equals the minimum
    all_points = np.concatenate([t.points_mm for t in tubes])
    r_max = max(float(t.radii_mm.max()) for t in tubes)
    lo = all_points.min(axis=0) - r_max - far
    hi = all_points.max(axis=0) + r_max + far
    shape = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    axes = [lo[k] + voxel_mm * np.arange(shape[k]) for k in range(3)]
    field = np.full(tuple(shape), far)
    for tube in tubes:
        # Evaluate each tube only in its own box: the rest of the grid stays at `far`.
        t_lo = tube.points_mm.min(axis=0) - tube.radii_mm.max() - far
        t_hi = tube.points_mm.max(axis=0) + tube.radii_mm.max() + far
        idx = [np.flatnonzero((axes[k] >= t_lo[k]) & (axes[k] <= t_hi[k])) for k in range(3)]
        block = np.ix_(*idx)
        grid = np.stack(np.meshgrid(*[axes[k][idx[k]] for k in range(3)], indexing="ij"), -1)
        d = tube_distance(tube, grid.reshape(-1, 3), far).reshape(grid.shape[:3])
        field[block] = smooth_min(field[block], d, blend_mm)
    # The grid's outer layer is at `far` > 0, so the zero level set is closed.
    verts, faces, _, _ = measure.marching_cubes(
        -field, level=0.0, spacing=(voxel_mm,) * 3, allow_degenerate=False)
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    if max_faces is not None and len(mesh.faces) > max_faces:
        mesh = decimate(mesh, max_faces)
    if mesh.volume < 0:
        mesh.invert()
    check_clean(mesh, what="generated arch")
    return mesh


def decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """Quadric decimation (VTK, installed with vmtk), preserving volume and topology."""
    import vtk
    from vtk.util.numpy_support import (
        numpy_to_vtk,
        numpy_to_vtkIdTypeArray,
        vtk_to_numpy,
    )

    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(mesh.vertices, float), deep=True))
    cells = vtk.vtkCellArray()
    offsets = numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(mesh.faces) + 1, 3), deep=True)
    connectivity = numpy_to_vtkIdTypeArray(mesh.faces.astype(np.int64).ravel(), deep=True)
    cells.SetData(offsets, connectivity)
    polydata = vtk.vtkPolyData()
    polydata.SetPoints(points)
    polydata.SetPolys(cells)
    decimation = vtk.vtkQuadricDecimation()
    decimation.SetInputData(polydata)
    decimation.SetTargetReduction(1.0 - max_faces / len(mesh.faces))
    decimation.VolumePreservationOn()
    decimation.Update()
    out = decimation.GetOutput()
    vertices = vtk_to_numpy(out.GetPoints().GetData())
    faces = vtk_to_numpy(out.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return trimesh.Trimesh(vertices, faces, process=True)


def check_clean(mesh: trimesh.Trimesh, what: str) -> None:
    """Raises unless the mesh is one watertight, consistently and outward wound component."""
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    if mesh.volume <= 0:
        problems.append("inward winding")
    n_components = len(mesh.split(only_watertight=False))
    if n_components != 1:
        problems.append(f"{n_components} components")
    if problems:
        raise AnatomyError(f"{what}: {', '.join(problems)}; raise the voxel resolution "
                           f"(--voxel-mm) or separate the tubes.")
