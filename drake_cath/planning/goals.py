"""Goals and avoid regions stated by branch, as a clinician states them: the wire is in the
target artery deep enough to track a catheter over it, and no tool has been into the vessel
to avoid. The point goal (‖p_tip − q‖ < ε) and avoid spheres of the paper stay the default.

    goal: {branch: LCCA, depth_mm: [20, null]}      # scenario YAML
    avoid: [{branch: LSA, beyond_mm: 3}, {branch: BCA, beyond_mm: 3}]

- A branch goal is reached when the innermost tool's tip is in that branch (the branch whose
  centreline it is nearest, drake_cath.anatomy.branches) at a depth in the interval (null:
  no upper bound).
- A branch avoid region is entered when any node of any tool is in that branch deeper than
  `beyond_mm`.

The route into a branch that leaves another branch partway (the bovine arch's LCCA off the BCA
trunk) turns off that branch at the child's ostium: `BranchGoal.way_exits` holds, for each branch
on the way except the root, the depth at which the next branch on the way leaves it. The guided
heuristic treats a way branch past its exit as a dead end (planning.guided.build_geodesic); the
tools may still go there.

Checked before planning (`resolve_branch_goal`): the branch exists, the depth interval lies
within the branch, and no avoid branch is the target's own parent (every route into the
target passes through it).
"""

import dataclasses
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from drake_cath.core.errors import PlanningError
from drake_cath.core.goal_defaults import DEFAULT_BEYOND_MM, DEFAULT_DEPTH_MM
from drake_cath.core.units import MM

# The targets `drake-cath plan --target` knows (supra-aortic branches).
TARGETS = ("LCCA", "RCCA", "LSA", "RSA", "BCA")


@dataclasses.dataclass
class BranchGoalSpec:
    """Scenario YAML `goal:`."""
    branch: str = ""
    depth_mm: list[Optional[float]] = dataclasses.field(
        default_factory=lambda: [DEFAULT_DEPTH_MM, None])


@dataclasses.dataclass
class BranchAvoidSpec:
    """One entry of the scenario YAML's `avoid:`."""
    branch: str = ""
    beyond_mm: float = DEFAULT_BEYOND_MM


@dataclasses.dataclass
class BranchGoal:
    branch: str
    index: int  # into the anatomy's BranchMap lines
    depth_m: tuple[float, float]  # (lo, hi); hi may be inf
    samples_W: np.ndarray  # the goal interval's centreline samples, world frame (m)
    # (branch index, depth m) for each branch on the way but the root: where the next branch
    # on the way leaves it. The root has none: the tools enter it from the start, not from
    # its first centreline point, so its depth does not run along the route.
    way_exits: tuple = ()

    def __post_init__(self):
        self._tree = cKDTree(self.samples_W)

    def past_way_exits(self, ids: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(n,) True where a labelled point is in a way branch deeper than its exit."""
        past = np.zeros(len(ids), bool)
        for index, exit_m in self.way_exits:
            past |= (ids == index) & (depth_m > exit_m)
        return past

    def way_exits_record(self, names: list[str]) -> list:
        return [[names[index], round(exit_m / MM, 4)] for index, exit_m in self.way_exits]

    def distance_m(self, p_W: np.ndarray) -> float:
        """Straight-line distance to the goal interval's centreline."""
        return float(self._tree.query(p_W)[0])

    def record(self) -> dict:
        hi = self.depth_m[1]
        return {"branch": self.branch,
                "depth_mm": [self.depth_m[0] / MM, None if np.isinf(hi) else hi / MM]}


@dataclasses.dataclass
class BranchAvoid:
    branch: str
    index: int
    beyond_m: float

    def record(self) -> dict:
        return {"branch": self.branch, "beyond_mm": self.beyond_m / MM}


def _require_labels(anatomy, what: str):
    branches = anatomy.branches
    if branches is None:
        raise PlanningError(
            f"{what}: the anatomy '{anatomy.spec.name}' has no branch labels; give its "
            f"branches centrelines in the anatomy YAML (branches[].centerline or .curves, "
            f"with parent), or use the point goal (target.point).")
    return branches


def _require_branch(branches, name: str, what: str):
    if not branches.has(name):
        raise PlanningError(f"{what}: the anatomy has no branch '{name}'; its labelled "
                            f"branches are {', '.join(branches.names)}.")


def resolve_branch_goal(anatomy, spec: BranchGoalSpec) -> BranchGoal:
    what = f"goal branch '{spec.branch}'"
    branches = _require_labels(anatomy, what)
    _require_branch(branches, spec.branch, what)
    if len(spec.depth_mm) != 2:
        raise PlanningError(f"{what}: depth_mm must be [lo, hi] (mm; hi may be null).")
    lo = 0.0 if spec.depth_mm[0] is None else float(spec.depth_mm[0])
    hi = np.inf if spec.depth_mm[1] is None else float(spec.depth_mm[1])
    length = branches.line(spec.branch).length_mm
    if not 0.0 <= lo <= hi:
        raise PlanningError(f"{what}: depth_mm [{lo:g}, {hi:g}] must satisfy 0 <= lo <= hi.")
    if lo >= length:
        raise PlanningError(f"{what}: depth {lo:g} mm is beyond the branch's labelled length "
                            f"({length:.1f} mm); choose a depth below it.")
    samples_A = branches.region_samples(spec.branch, (lo, min(hi, length))) * MM
    samples_W = samples_A @ anatomy.X_WAp.rotation().matrix().T + anatomy.X_WAp.translation()
    way = [spec.branch] + branches.ancestors(spec.branch)  # target ... root
    exits = tuple((branches.index(parent), branches.ostium_depth_mm(child) * MM)
                  for child, parent in zip(way[:-1], way[1:])
                  if branches.line(parent).parent is not None)
    return BranchGoal(spec.branch, branches.index(spec.branch), (lo * MM, hi * MM), samples_W,
                      exits)


def resolve_branch_avoid(anatomy, specs: list[BranchAvoidSpec],
                         goal_branch: Optional[str] = None) -> list[BranchAvoid]:
    out = []
    for spec in specs:
        what = f"avoid branch '{spec.branch}'"
        branches = _require_labels(anatomy, what)
        _require_branch(branches, spec.branch, what)
        if goal_branch is not None and spec.branch in branches.ancestors(goal_branch):
            raise PlanningError(f"{what} is on the way to the target: '{goal_branch}' leaves "
                                f"it, so every route to the goal enters it; remove it from "
                                f"'avoid'.")
        if not spec.beyond_mm >= 0:
            raise PlanningError(f"{what}: beyond_mm must be >= 0, got {spec.beyond_mm}.")
        out.append(BranchAvoid(spec.branch, branches.index(spec.branch), spec.beyond_mm * MM))
    return out


def default_avoid(branches, target: str) -> list[BranchAvoidSpec]:
    """The target's siblings on the way (an anatomy's BranchMap): every branch that leaves
    the target's parent or one of its ancestors, except those ancestors themselves."""
    way = branches.ancestors(target)
    siblings = [child for parent in way for child in branches.children(parent)
                if child != target and child not in way]
    return [BranchAvoidSpec(name, DEFAULT_BEYOND_MM) for name in siblings]
