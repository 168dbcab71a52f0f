"""Branch regions: the anatomy's vessels as labelled centrelines, and which branch (at which
depth) a point of the lumen is in.

Each labelled branch has a centreline that starts at its ostium (where it leaves its parent,
depth s = 0) and runs outward, and a lumen radius. A point belongs to the branch whose
centreline it is nearest to, at that branch's depth (the arclength of the nearest centreline
point from the ostium), as vessel-analysis tools split a tree (VMTK's branch extractor and
clipper group surface points by their nearest centreline the same way). A root vessel (the
aorta) has no parent; its depth runs from the centreline's first point.

Where the centrelines come from (the anatomy YAML's `branches[]`):
- `centerline: [[x, y, z], ...]`: the polyline itself, ostium first (the generated arches:
  drake_cath.anatomy.arch writes them);
- `curves: [name, ...]`: 3D Slicer curves of the YAML's `centerlines:` folder, chained
  outward (each joins the chain at the chain's point nearest its first point) and cut at the
  chain's point nearest the branch's `point` (its ostium) (the stEVE tree).

The lookup is a KD-tree over the centrelines resampled every RESAMPLE_MM, so a label costs
a few µs a point; it agrees with the exact nearest polyline point except where two
centrelines are within RESAMPLE_MM / 2 of equally near (tests/test_branches.py).
"""

import dataclasses
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from drake_cath.anatomy.arch_mesh import resample_polyline
from drake_cath.anatomy.centerlines import MM_PER_UNIT, read_slicer_curves
from drake_cath.anatomy.spec import AnatomySpec
from drake_cath.core.errors import AnatomyError

RESAMPLE_MM = 0.25


@dataclasses.dataclass
class BranchLine:
    name: str
    parent: Optional[str]
    points_mm: np.ndarray  # (n, 3) frame A, ostium first
    radius_mm: float

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_mm, axis=0), axis=1).sum())


class BranchMap:
    """The labelled branches of one anatomy (frame A, mm) and the point -> (branch, depth)
    lookup."""

    def __init__(self, lines: list[BranchLine]):
        names = [line.name for line in lines]
        if len(set(names)) != len(names):
            raise AnatomyError(f"branch names repeat in {names}; give each branch one entry.")
        for line in lines:
            if line.parent is not None and line.parent not in names:
                raise AnatomyError(f"branch '{line.name}' names parent '{line.parent}', which "
                                   f"has no centreline; label the parent too.")
        self.lines = list(lines)
        self._index = {name: k for k, name in enumerate(names)}
        points, ids, depths = [], [], []
        for k, line in enumerate(lines):
            p, s = resample_polyline(np.asarray(line.points_mm, float), RESAMPLE_MM)
            points.append(p)
            ids.append(np.full(len(p), k))
            depths.append(s)
        self.samples_mm = np.concatenate(points)
        self.sample_branch = np.concatenate(ids)
        self.sample_depth_mm = np.concatenate(depths)
        self._tree = cKDTree(self.samples_mm)

    @property
    def names(self) -> list[str]:
        return [line.name for line in self.lines]

    def has(self, name: str) -> bool:
        return name in self._index

    def index(self, name: str) -> int:
        return self._index[name]

    def line(self, name: str) -> BranchLine:
        return self.lines[self._index[name]]

    def children(self, name: str) -> list[str]:
        return [line.name for line in self.lines if line.parent == name]

    def ancestors(self, name: str) -> list[str]:
        """The parent, its parent, ... up to the root."""
        out, parent = [], self.line(name).parent
        while parent is not None:
            out.append(parent)
            parent = self.line(parent).parent
        return out

    def label(self, p_mm) -> tuple[np.ndarray, np.ndarray]:
        """(branch index, depth mm) of each point (n, 3), frame A, mm."""
        _, k = self._tree.query(np.atleast_2d(p_mm))
        return self.sample_branch[k], self.sample_depth_mm[k]

    def ostium_depth_mm(self, name: str) -> float:
        """How far along its parent a branch leaves it: the parent's depth (mm) at the parent's
        centreline sample nearest the branch's ostium (its centreline's first point)."""
        parent = self._index[self.line(name).parent]
        mine = self.sample_branch == parent
        gap = np.linalg.norm(self.samples_mm[mine] - self.line(name).points_mm[0], axis=1)
        return float(self.sample_depth_mm[mine][int(np.argmin(gap))])

    def path_length_mm(self, p_mm, name: str, depth_mm: float) -> float:
        """Along the centrelines from the point p (mm, on the root vessel) to `name` at
        `depth_mm` past its ostium: down the root to the way's first branch, then from each
        parent's nearest point to the child's ostium and along the child."""
        way = [name] + self.ancestors(name)  # target ... root
        way.reverse()
        here = np.asarray(p_mm, float)
        total = 0.0
        for parent, child in zip(way[:-1], way[1:]):
            line = self.line(parent)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(
                np.diff(line.points_mm, axis=0), axis=1))])
            k0 = int(np.argmin(np.linalg.norm(line.points_mm - here, axis=1)))
            ostium = self.line(child).points_mm[0]
            k1 = int(np.argmin(np.linalg.norm(line.points_mm - ostium, axis=1)))
            total += abs(s[k1] - s[k0]) + float(np.linalg.norm(ostium - line.points_mm[k1]))
            here = ostium
        return total + float(depth_mm)

    def region_samples(self, name: str, depth_mm: tuple[float, float]) -> np.ndarray:
        """Centreline samples of a branch within a depth interval (mm, frame A)."""
        k = self._index[name]
        s = self.sample_depth_mm
        mask = (self.sample_branch == k) & (s >= depth_mm[0]) & (s <= depth_mm[1])
        return self.samples_mm[mask]


def _chain(curves: list[np.ndarray], ostium: Optional[np.ndarray]) -> np.ndarray:
    """The curves joined outward; the first starts at its end nearest the ostium (a root
    vessel's, with no ostium, ends where the second curve starts)."""
    chain = np.asarray(curves[0], float)
    if ostium is None and len(curves) > 1:
        ends = np.vstack([curves[1][0], curves[1][-1]])
        reverse = np.min(np.linalg.norm(ends - chain[0], axis=1)) < \
            np.min(np.linalg.norm(ends - chain[-1], axis=1))
    else:
        reverse = ostium is not None and \
            np.linalg.norm(chain[-1] - ostium) < np.linalg.norm(chain[0] - ostium)
    if reverse:
        chain = chain[::-1]
    for curve in curves[1:]:
        curve = np.asarray(curve, float)
        if np.min(np.linalg.norm(chain - curve[-1], axis=1)) < \
                np.min(np.linalg.norm(chain - curve[0], axis=1)):
            curve = curve[::-1]
        join = int(np.argmin(np.linalg.norm(chain - curve[0], axis=1)))
        chain = np.vstack([chain[:join + 1], curve])
    return chain


def branch_lines(spec: AnatomySpec) -> list[BranchLine]:
    """The labelled branches of an anatomy YAML (frame A, mm); empty when it has none."""
    scale = MM_PER_UNIT[spec.units]
    curves = None
    lines = []
    for branch in spec.branches:
        if branch.centerline:
            points = np.asarray(branch.centerline, float) * scale
        elif branch.curves:
            if curves is None:
                if not spec.centerlines:
                    raise AnatomyError(f"{spec.name}: branch '{branch.name}' names curves but "
                                       f"the YAML has no 'centerlines:' folder.")
                curves = dict(read_slicer_curves(spec.centerlines_path()))
            missing = [c for c in branch.curves if c not in curves]
            if missing:
                raise AnatomyError(f"{spec.name}: branch '{branch.name}': no curve named "
                                   f"{missing} in {spec.centerlines_path()}.")
            ostium = np.asarray(branch.point, float) * scale if branch.parent else None
            points = _chain([curves[c] for c in branch.curves], ostium)
            if ostium is not None:
                points = points[int(np.argmin(np.linalg.norm(points - ostium, axis=1))):]
        else:
            continue
        if len(points) < 2 or points.shape[1:] != (3,):
            raise AnatomyError(f"{spec.name}: branch '{branch.name}' needs a centreline of at "
                               f"least two points [x, y, z].")
        if branch.radius_mm is None:
            raise AnatomyError(f"{spec.name}: labelled branch '{branch.name}' needs radius_mm.")
        lines.append(BranchLine(branch.name, branch.parent, points, float(branch.radius_mm)))
    return lines


def branch_map(spec: AnatomySpec) -> Optional[BranchMap]:
    lines = branch_lines(spec)
    return BranchMap(lines) if lines else None
