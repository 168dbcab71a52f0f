"""Vessel centrelines and radii: read 3D Slicer `.mrk.json` curves, or extract them with VMTK.

Everything here is in the anatomy's own frame A, in millimetres.

- Slicer curves (`centerlines:` in the anatomy YAML): a folder of `.mrk.json` files (or one
  file), each a markup `Curve`. Their header says `coordinateSystem: LPS`, but Slicer writes
  the control points in the coordinates of the model they were extracted from; the stEVE
  tree's points lie inside its mesh as stored (96 % of 1,766 points inside; after an
  LPS->RAS flip, x -> -x, y -> -y, none are), so no flip is applied unless asked for. The
  lumen radius along a curve is the largest wall distance within its cross-section near
  the curve (see `inscribed_radius_mm`).
- VMTK (`vmtk` 1.5.2): its Voronoi-diagram centrelines need a fine, regular surface: on the
  stEVE tree's ~6 mm facets they fail. The lumen is therefore first remeshed through a
  voxel image (0.6 mm; VTK's stencil of the closed surface, a one-voxel Gaussian, marching
  cubes, quadric decimation), optionally cut to a box around the seeds, whose faces close
  the cut vessels. The radius is VMTK's maximum inscribed sphere radius. Results are cached
  on disk, keyed by the mesh, the seeds and the resolution.

Branches are labelled with the anatomy YAML's branch names: each branch point picks the
nearest centreline.
"""

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

from drake_cath.anatomy import mesh_io
from drake_cath.anatomy.arch_mesh import decimate
from drake_cath.anatomy.spec import AnatomySpec
from drake_cath.core.errors import AnatomyError

MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
DEFAULT_VOXEL_MM = 0.6
# Margin of the extraction box around the seeds: room for the ostia and a few cm of branch.
REGION_MARGIN_MM = 30.0



@contextlib.contextmanager
def stdout_to_stderr():
    """VMTK prints progress on the C-level stdout; keep stdout for a command's own output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)

@dataclasses.dataclass
class Centerline:
    name: str
    points_mm: np.ndarray  # (n, 3)
    radii_mm: np.ndarray  # (n,) lumen radius at each point


# -- 3D Slicer markups -------------------------------------------------------------------------

def read_slicer_curves(path, flip_lps_to_ras: bool = False) -> list[tuple[str, np.ndarray]]:
    """Named control-point polylines (mm) from a `.mrk.json` file or a folder of them."""
    path = Path(path)
    files = sorted(path.glob("*.mrk.json")) if path.is_dir() else [path]
    if not files or not all(f.is_file() for f in files):
        raise AnatomyError(f"no 3D Slicer .mrk.json centerline files at {path}; point "
                           f"'centerlines:' in the anatomy YAML to their folder.")
    curves = []
    for file in files:
        try:
            markups = json.loads(file.read_text())["markups"]
        except (ValueError, KeyError) as e:
            raise AnatomyError(f"{file}: not a 3D Slicer markups file ({e}); export the "
                               f"centerline from Slicer as .mrk.json.") from None
        stem = file.name.removesuffix(".mrk.json")
        for k, markup in enumerate(markups):
            points = np.array([c["position"] for c in markup.get("controlPoints", [])], float)
            if len(points) < 2:
                continue
            scale = MM_PER_UNIT.get(markup.get("coordinateUnits", "mm"), 1.0)
            points = points * scale
            if flip_lps_to_ras and markup.get("coordinateSystem", "LPS") == "LPS":
                points = points * [-1.0, -1.0, 1.0]
            curves.append((markup.get("name") or (stem if len(markups) == 1 else f"{stem}-{k}"),
                           points))
    return curves


def inscribed_radius_mm(mesh_mm: trimesh.Trimesh, points_mm: np.ndarray,
                        iterations: int = 12, max_shift_mm: float = 5.0) -> np.ndarray:
    """Lumen radius at each point of a polyline: the largest distance to the wall reached by
    moving the point within its cross-section plane (gradient ascent of the wall distance,
    at most `max_shift_mm`). On the axis this is the wall distance; hand-drawn or coarse-mesh
    curves run a few mm off the axis, where the plain wall distance would be too small."""
    tangent = np.gradient(points_mm, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    p = np.array(points_mm, float)
    best = np.zeros(len(p))
    step = np.full(len(p), 1.0)
    for _ in range(iterations):
        closest, distance, _ = trimesh.proximity.closest_point(mesh_mm, p)
        improved = distance > best
        best = np.where(improved, distance, best)
        step = np.where(improved, step, 0.5 * step)
        away = p - closest
        away -= np.sum(away * tangent, axis=1, keepdims=True) * tangent
        away /= np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-12)
        p = p + (np.minimum(step, 0.5 * distance))[:, None] * away
        shift = p - points_mm
        too_far = np.linalg.norm(shift, axis=1) > max_shift_mm
        p[too_far] = points_mm[too_far] + shift[too_far] * (
            max_shift_mm / np.linalg.norm(shift[too_far], axis=1))[:, None]
    return best


# -- voxel remesh + VMTK ------------------------------------------------------------------------

def _to_polydata(mesh: trimesh.Trimesh):
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray

    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(mesh.vertices, float), deep=True))
    cells = vtk.vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(mesh.faces) + 1, 3), deep=True),
                  numpy_to_vtkIdTypeArray(mesh.faces.astype(np.int64).ravel(), deep=True))
    polydata = vtk.vtkPolyData()
    polydata.SetPoints(points)
    polydata.SetPolys(cells)
    return polydata


def voxelize(mesh_mm: trimesh.Trimesh, voxel_mm: float, lo: np.ndarray, hi: np.ndarray):
    """Binary lumen image (i, j, k) = (x, y, z) of the closed surface over the box [lo, hi]."""
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy

    shape = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    image = vtk.vtkImageData()
    image.SetOrigin(*lo)
    image.SetSpacing(voxel_mm, voxel_mm, voxel_mm)
    image.SetExtent(0, shape[0] - 1, 0, shape[1] - 1, 0, shape[2] - 1)
    image.AllocateScalars(vtk.VTK_UNSIGNED_CHAR, 1)
    image.GetPointData().GetScalars().Fill(1)
    stencil = vtk.vtkPolyDataToImageStencil()
    stencil.SetInputData(_to_polydata(mesh_mm))
    stencil.SetOutputOrigin(*lo)
    stencil.SetOutputSpacing(voxel_mm, voxel_mm, voxel_mm)
    stencil.SetOutputWholeExtent(image.GetExtent())
    cut = vtk.vtkImageStencil()
    cut.SetInputData(image)
    cut.SetStencilConnection(stencil.GetOutputPort())
    cut.ReverseStencilOff()
    cut.SetBackgroundValue(0)
    cut.Update()
    flat = vtk_to_numpy(cut.GetOutput().GetPointData().GetScalars())
    return flat.reshape(shape[2], shape[1], shape[0]).transpose(2, 1, 0).astype(bool)


def voxel_remesh(mesh_mm: trimesh.Trimesh, voxel_mm: float = DEFAULT_VOXEL_MM, box=None,
                 keep_near: np.ndarray | None = None, max_faces: int = 60_000) -> trimesh.Trimesh:
    """A fine, regular, closed surface of the lumen inside `box` ((lo, hi) mm, default: all)."""
    lo, hi = (mesh_mm.bounds if box is None else box)
    lo = np.maximum(np.asarray(lo, float), mesh_mm.bounds[0] - 2 * voxel_mm)
    hi = np.minimum(np.asarray(hi, float), mesh_mm.bounds[1] + 2 * voxel_mm)
    inside = np.pad(voxelize(mesh_mm, voxel_mm, lo, hi), 2)  # closes the box's cut faces
    labels, n = ndimage.label(inside)
    if n == 0:
        raise AnatomyError("the lumen is empty at this voxel size; check the mesh units.")
    if keep_near is not None and n > 1:  # the component holding the seeds
        ijk = np.round((np.atleast_2d(keep_near) - lo) / voxel_mm).astype(int) + 2
        ijk = np.clip(ijk, 0, np.array(inside.shape) - 1)
        keep = np.bincount(labels[tuple(ijk.T)], minlength=n + 1)[1:].argmax() + 1
    else:
        keep = np.bincount(labels.ravel())[1:].argmax() + 1
    smooth = ndimage.gaussian_filter((labels == keep).astype(np.float32), sigma=1.0)
    verts, faces, _, _ = measure.marching_cubes(smooth, level=0.5, spacing=(voxel_mm,) * 3)
    remeshed = trimesh.Trimesh(verts + lo - 2 * voxel_mm, faces, process=True)
    if len(remeshed.faces) > max_faces:
        remeshed = decimate(remeshed, max_faces)
    if remeshed.volume < 0:
        remeshed.invert()
    return remeshed


def _require_vmtk():
    try:
        import vmtk.vmtkscripts  # noqa: F401  (also brings vtk)
    except ImportError as e:
        raise AnatomyError(f"VMTK is not importable ({e}); install it with "
                           f"`pip install vmtk==1.5.2`, or give 3D Slicer centerlines in the "
                           f"anatomy YAML.") from None


def vmtk_centerlines(mesh_mm: trimesh.Trimesh, source_mm, targets_mm: dict,
                     step_mm: float = 0.5) -> list[Centerline]:
    """VMTK centrelines from the source to each named target (all mm, frame A); each line
    runs source -> target and carries the maximum inscribed sphere radius."""
    _require_vmtk()
    import vtk
    from vmtk import vmtkscripts
    from vtk.util.numpy_support import vtk_to_numpy

    names = list(targets_mm)
    extractor = vmtkscripts.vmtkCenterlines()
    log = io.StringIO()  # VMTK logs to stdout, which would corrupt `--json` output
    extractor.OutputStream = log
    extractor.ExitOnError = 0
    extractor.Surface = _to_polydata(mesh_mm)
    extractor.SeedSelectorName = "pointlist"
    extractor.SourcePoints = [float(x) for x in source_mm]
    extractor.TargetPoints = [float(x) for n in names for x in targets_mm[n]]
    extractor.AppendEndPoints = 0
    extractor.Resampling = 1
    extractor.ResamplingStepLength = step_mm
    warnings_were_on = vtk.vtkObject.GetGlobalWarningDisplay()
    vtk.vtkObject.GlobalWarningDisplayOff()
    try:
        extractor.Execute()
    except RuntimeError as e:
        raise AnatomyError(f"VMTK failed ({e}); check that the start and branch points lie "
                           f"inside one connected lumen, or lower the remesh voxel size.") from None
    finally:
        vtk.vtkObject.SetGlobalWarningDisplay(warnings_were_on)
    lines = extractor.Centerlines
    if lines is None or lines.GetNumberOfCells() != len(names):
        raise AnatomyError("VMTK found no centerline between the seeds; check that the start "
                           "and branch points lie inside one connected lumen.")
    points = vtk_to_numpy(lines.GetPoints().GetData())
    radii = vtk_to_numpy(lines.GetPointData().GetArray("MaximumInscribedSphereRadius"))
    result = []
    for i in range(lines.GetNumberOfCells()):
        cell = lines.GetCell(i)
        ids = np.array([cell.GetPointId(k) for k in range(cell.GetNumberOfPoints())])
        line_points = points[ids]
        # VMTK keeps the targets' order; match by end point anyway (robust to reordering).
        end = np.argmin([np.linalg.norm(line_points[-1] - targets_mm[n]) for n in names])
        result.append(Centerline(names[end], line_points.copy(), radii[ids].astype(float)))
    return result


# -- anatomy-level API --------------------------------------------------------------------------

def _spec_and_mesh(anatomy_or_spec):
    """(spec, mesh in mm in frame A, mesh digest) from an Anatomy or an AnatomySpec."""
    if isinstance(anatomy_or_spec, AnatomySpec):

        spec = anatomy_or_spec
        mesh, _ = mesh_io.load_mesh(spec.mesh_path(), spec.units)
    else:
        spec = anatomy_or_spec.spec
        mesh = trimesh.Trimesh(np.asarray(anatomy_or_spec.mesh_A.vertices) * 1000.0,
                               anatomy_or_spec.mesh_A.faces, process=False)
    digest = hashlib.sha256(np.ascontiguousarray(mesh.vertices, "<f8").tobytes()
                            + np.ascontiguousarray(mesh.faces, "<i8").tobytes()).hexdigest()
    return spec, mesh, digest


def _seeds_mm(spec: AnatomySpec):
    """The start and one target per named vessel (mm). The task target and the avoid centres
    lie deepest in their branches, so they come first; branch points (often the ostia) add
    the vessels not named yet. Points within 5 mm of the start (same vessel) are skipped."""
    scale = MM_PER_UNIT[spec.units]
    source = np.asarray(spec.start.point, float) * scale
    targets = {spec.target.branch or "target": np.asarray(spec.target.point, float) * scale}
    for region in spec.avoid:
        targets.setdefault(region.name, np.asarray(region.center, float) * scale)
    for branch in spec.branches:
        targets.setdefault(branch.name, np.asarray(branch.point, float) * scale)
    targets = {n: p for n, p in targets.items() if np.linalg.norm(p - source) > 5.0}
    return source, targets


def cache_dir() -> Path:
    root = os.environ.get("DRAKE_CATH_CACHE") or Path.home() / ".cache" / "drake_cath"
    return Path(root) / "centerlines"


def lines_cache_path(digest: str, seeds_mm: np.ndarray, settings: list, prefix: str = "") -> Path:
    """Where VMTK lines for this mesh (its digest), these seeds and settings are cached."""
    h = hashlib.sha256(digest.encode())
    h.update(np.round(seeds_mm, 4).tobytes())
    h.update(json.dumps(settings).encode())
    return cache_dir() / f"{prefix}{h.hexdigest()[:24]}.npz"


def load_cached_lines(path: Path):
    """(lines, the other arrays saved with them), or None when nothing is cached there."""
    if not path.is_file():
        return None
    data = np.load(path, allow_pickle=False)
    lines = [Centerline(str(n), data[f"p{i}"], data[f"r{i}"]) for i, n in enumerate(data["names"])]
    line_keys = {"names"} | {f"{c}{i}" for i in range(len(lines)) for c in "pr"}
    return lines, {k: data[k] for k in data.files if k not in line_keys}


def save_cached_lines(path: Path, lines: list, **extra):
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"p{i}": c.points_mm for i, c in enumerate(lines)}
    arrays.update({f"r{i}": c.radii_mm for i, c in enumerate(lines)})
    np.savez(path, names=np.array([c.name for c in lines]), **extra, **arrays)


def extract_centerlines(mesh_mm: trimesh.Trimesh, source_mm, targets_mm: dict,
                        voxel_mm: float = DEFAULT_VOXEL_MM, region: str = "seeds",
                        digest: str | None = None, use_cache: bool = True) -> list[Centerline]:
    """Voxel remesh (0.6 mm) + VMTK, cached. `region`: "seeds" cuts a box around the seeds
    (REGION_MARGIN_MM), "all" remeshes the whole lumen."""
    seeds = np.vstack([source_mm, *targets_mm.values()])
    if region == "seeds":
        box = (seeds.min(axis=0) - REGION_MARGIN_MM, seeds.max(axis=0) + REGION_MARGIN_MM)
    else:
        box = None
    key = None
    if use_cache and digest:
        key = lines_cache_path(digest, seeds, [list(targets_mm), voxel_mm, region,
                                               REGION_MARGIN_MM])
        cached = load_cached_lines(key)
        if cached is not None:
            return cached[0]
    _require_vmtk()
    remeshed = voxel_remesh(mesh_mm, voxel_mm, box, keep_near=seeds)
    lines = vmtk_centerlines(remeshed, source_mm, targets_mm)
    if key is not None:
        save_cached_lines(key, lines)
    return lines


def centerlines(anatomy_or_spec, *, method: str = "auto", voxel_mm: float = DEFAULT_VOXEL_MM,
                use_cache: bool = True) -> list[Centerline]:
    """The anatomy's centrelines (frame A, mm) with radii. method: "slicer" (the YAML's
    `centerlines:` curves), "vmtk", or "auto" (Slicer curves when the YAML has them)."""
    spec, mesh, digest = _spec_and_mesh(anatomy_or_spec)
    if method == "slicer" or (method == "auto" and spec.centerlines):
        if not spec.centerlines:
            raise AnatomyError(f"{spec.name}: no 'centerlines:' folder in the anatomy YAML; "
                               f"add one or use the VMTK extraction.")
        curves = read_slicer_curves(spec.centerlines_path())
        return [Centerline(name, p, inscribed_radius_mm(mesh, p)) for name, p in curves]
    source, targets = _seeds_mm(spec)
    if not targets:
        raise AnatomyError(f"{spec.name}: no branch points away from the start to extract "
                           f"centerlines toward; list the branches in the anatomy YAML.")
    return extract_centerlines(mesh, source, targets, voxel_mm, digest=digest,
                               use_cache=use_cache)


def centerline_polylines(anatomy_or_spec, **kwargs) -> dict[str, np.ndarray]:
    """Named centrelines for plotting: {name: (n, 3) points in frame A, mm}."""
    return {c.name: c.points_mm for c in centerlines(anatomy_or_spec, **kwargs)}


def branch_radii(anatomy_or_spec, **kwargs) -> list[dict]:
    """For each branch named in the YAML: the nearest centreline point to its branch point and
    the lumen radius there. Returns [{name, radius_mm, point_mm, centerline, offset_mm}],
    offset_mm being the distance from the YAML's point to that centreline point."""
    spec = anatomy_or_spec if isinstance(anatomy_or_spec, AnatomySpec) else anatomy_or_spec.spec
    lines = centerlines(anatomy_or_spec, **kwargs)
    scale = MM_PER_UNIT[spec.units]
    named = list(spec.branches) or []
    result = []
    for branch in named:
        p = np.asarray(branch.point, float) * scale
        best = min(((np.linalg.norm(c.points_mm - p, axis=1), c) for c in lines),
                   key=lambda dc: dc[0].min())
        d, line = best
        k = int(np.argmin(d))
        result.append(dict(name=branch.name, radius_mm=round(float(line.radii_mm[k]), 2),
                           point_mm=[round(float(x), 2) for x in line.points_mm[k]],
                           centerline=line.name, offset_mm=round(float(d[k]), 2)))
    return result
