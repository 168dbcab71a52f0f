"""The robustness study's grid and the coronal-plane perturbation X_AAp(a, b, α).

The paper (section IV-B) moved the phantom on the coronal plane while the tools stayed
clamped: a lateral shift a, an axial shift b and a rotation α about the axis normal to the
coronal plane. Here those are defined in the anatomy's own frame A:

- ê_a (`frame.lateral`): +a, toward the patient's left; ê_b (`frame.axial`): +b, superior.
  The defaults are the DICOM LPS axes of the bundled arches (models/anatomy/README.md: x =
  patient left, y = posterior, z = superior), so ê_a = +x, ê_b = +z. Another anatomy in
  another frame gives its own (the stEVE tree: models/studies/steve_frame.yaml).
- n = ê_a × ê_b (anterior, toward an A/P fluoroscope's viewer); α is right-handed about n,
  so +α turns the patient's left side upward (counter-clockwise in an A/P image).
- The rotation centre c is an anatomical point (default `start`, the introducer point in
  the descending aorta, where the tools are clamped): rotating about it leaves the start
  where it is, so α alone never pushes the introducer into the wall.

    X_AAp:  p_A  ->  c + R(n, α) (p_A - c) + a ê_a + b ê_b

The vessels sit at X_WA · X_AAp while the tools' base stays at the nominal start
(drake_cath.anatomy.anatomy). The grid spec is a typed YAML (`load_grid_spec`).
"""

import dataclasses
import itertools
import math
from typing import Optional

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix

from drake_cath.core.config import load_typed
from drake_cath.core.errors import ConfigError
from drake_cath.core.kinematics import unit
from drake_cath.core.units import MM

AXES = ("a_mm", "b_mm", "alpha_deg")  # the anatomy's motion
# ... and the wall friction μ of both tools, replayed with friction in the shapes
# (drake_cath.statics.friction): the fourth axis.
FRICTION_AXIS = "mu"
STUDY_AXES = AXES + (FRICTION_AXIS,)
AXIS_LABELS = {"a_mm": "lateral shift a (mm)", "b_mm": "axial shift b (mm)",
               "alpha_deg": "rotation α (deg)", "mu": "wall friction μ"}
# The paper's tolerance ranges (section IV-B), for the summary table.
PAPER_RANGES = {"a_mm": (-5.0, 10.0), "b_mm": (-7.5, 10.0), "alpha_deg": (-5.0, 10.0)}


@dataclasses.dataclass
class AxisRange:
    lo: float = -15.0
    hi: float = 15.0
    step: float = 2.5

    def values(self) -> list[float]:
        """lo..hi in steps, always through 0 when 0 lies inside (the nominal point)."""
        if self.step <= 0 or self.hi < self.lo:
            raise ConfigError(f"axis range lo={self.lo} hi={self.hi} step={self.step}: need "
                              f"lo <= hi and step > 0.")
        below = np.arange(0.0, self.lo - 1e-9, -self.step)[1:] if self.lo < 0 else []
        above = np.arange(0.0, self.hi + 1e-9, self.step) if self.hi >= 0 else []
        if self.lo > 0 or self.hi < 0:  # a range that excludes the nominal point
            n = int(math.floor((self.hi - self.lo) / self.step + 1e-9))
            return [round(self.lo + i * self.step, 9) for i in range(n + 1)]
        return sorted(round(float(v), 9) for v in [*below, *above])


@dataclasses.dataclass
class OneAxisGrid:
    # Each axis is swept alone, the others at 0; an axis left out of `axes` is not swept.
    axes: list[str] = dataclasses.field(default_factory=lambda: list(AXES))
    a_mm: AxisRange = dataclasses.field(default_factory=AxisRange)
    b_mm: AxisRange = dataclasses.field(default_factory=AxisRange)
    alpha_deg: AxisRange = dataclasses.field(default_factory=AxisRange)
    # Swept when `axes` lists it: the published range of wet hydrophilic coatings.
    mu: AxisRange = dataclasses.field(default_factory=lambda: AxisRange(0.0, 0.1, 0.02))


def _coarse():
    return AxisRange(-15.0, 15.0, 5.0)


@dataclasses.dataclass
class JointGrid:
    # Pairs of axes swept together (the third at 0), on a coarser lattice; [] disables it.
    pairs: list[list[str]] = dataclasses.field(
        default_factory=lambda: [["a_mm", "b_mm"], ["a_mm", "alpha_deg"], ["b_mm", "alpha_deg"]])
    a_mm: AxisRange = dataclasses.field(default_factory=_coarse)
    b_mm: AxisRange = dataclasses.field(default_factory=_coarse)
    alpha_deg: AxisRange = dataclasses.field(default_factory=_coarse)
    mu: AxisRange = dataclasses.field(default_factory=lambda: AxisRange(0.0, 0.1, 0.05))


@dataclasses.dataclass
class PerturbationFrame:
    """The coronal-plane axes in the anatomy frame A (module doc)."""
    lateral: list[float] = dataclasses.field(default_factory=lambda: [1.0, 0.0, 0.0])
    axial: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])
    # A landmark of the anatomy: start, target, avoid:<name> or branch:<name> ...
    center: str = "start"
    # ... or an explicit point in A (mm), which wins over `center`.
    center_mm: Optional[list[float]] = None


@dataclasses.dataclass
class RobustSettings:
    # The perturbations [a_mm, b_mm, alpha_deg] a robust plan must work in, besides the
    # nominal anatomy. Empty (the default): on the a and α axes, the ends of the nominal
    # plan's tolerance ranges and the first failing grid points beyond them
    # (drake_cath.study.robust.adaptive_samples).
    samples: list[list[float]] = dataclasses.field(default_factory=list)
    # Explored-configuration budget of each robust search (each costs 1 + len(samples)
    # moves, so the scenario's nominal budget would be several times its CPU); null keeps
    # the scenario's.
    max_explored: Optional[int] = 800
    # At most this many searches (each with the budget above): the first plans against the
    # samples the nominal plan already meets and the first other sample, each next one adds
    # the next sample, keeping the last plan that met all of its samples
    # (drake_cath.study.robust.plan_robust).
    rounds: int = 3
    # With adaptive samples, at most this many robust plans in turn, each planned against
    # the samples its predecessor's study suggests (the ends of its ranges and the near
    # misses beyond them), while every range stays at least as wide and one widens
    # (drake_cath.study.cli.widen_robustly). 1: one robust plan, from the nominal study.
    widenings: int = 1


@dataclasses.dataclass
class GridSpec:
    one_axis: OneAxisGrid = dataclasses.field(default_factory=OneAxisGrid)
    joint: JointGrid = dataclasses.field(default_factory=JointGrid)
    frame: PerturbationFrame = dataclasses.field(default_factory=PerturbationFrame)
    robust: RobustSettings = dataclasses.field(default_factory=RobustSettings)


@dataclasses.dataclass(frozen=True)
class GridPoint:
    a_mm: float
    b_mm: float
    alpha_deg: float
    group: str  # "a_mm" / "b_mm" / "alpha_deg" / "mu" (one axis), "a_mm+b_mm" (joint), ...
    mu: float = 0.0  # wall friction of both tools (0: the frictionless statics)

    def key(self):
        """(a, b, α), and μ after them when it is not 0."""
        key = (round(self.a_mm, 6), round(self.b_mm, 6), round(self.alpha_deg, 6))
        return key + (round(self.mu, 6),) if self.mu else key

    def as_dict(self) -> dict:
        return {"a_mm": self.a_mm, "b_mm": self.b_mm, "alpha_deg": self.alpha_deg,
                "mu": self.mu}


# Tool-parameter truth axes of a closed-loop study (loop.truth.TruthSpec), with the value the
# tools' YAML has: the controller plans with that one while the truth world has the other.
TOOL_AXES = {"ei_scale": 1.0, "bend_deg": 0.0, "hub_loss": 0.0}


@dataclasses.dataclass(frozen=True)
class ToolPoint(GridPoint):
    """A grid point whose truth world also has one tool parameter off (group: its name)."""
    value: float = 0.0

    def key(self):
        return (*super().key(), self.group, round(self.value, 6))

    def as_dict(self) -> dict:
        return {**super().as_dict(), self.group: self.value, "truth_tools": True}


def parse_truth_tools(texts) -> list[ToolPoint]:
    """`ei_scale=0.7,1.3 bend_deg=-10,10`: each value alone, the anatomy unmoved."""
    points = []
    for text in texts or []:
        key, _, values = text.partition("=")
        try:
            numbers = [float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            numbers = []
        if key not in TOOL_AXES or not numbers:
            raise ConfigError(f"--truth-tools: '{text}' is not KEY=V1,V2,... with KEY one of "
                              f"{', '.join(TOOL_AXES)}; e.g. ei_scale=0.7,1.3 bend_deg=-10,10.")
        if key == "ei_scale" and min(numbers) <= 0 or \
                key == "hub_loss" and not all(0 <= v < 1 for v in numbers):
            raise ConfigError(f"--truth-tools: {text}: ei_scale must be positive and hub_loss "
                              f"a fraction in [0, 1).")
        points += [ToolPoint(0.0, 0.0, 0.0, key, value=v) for v in numbers]
    return points


def load_grid_spec(path) -> GridSpec:
    spec = load_typed(GridSpec, path, what="study grid")
    check_grid_spec(spec, where=str(path))
    return spec


def check_grid_spec(spec: GridSpec, where: str = "grid") -> GridSpec:
    for axis in spec.one_axis.axes:
        if axis not in STUDY_AXES:
            raise ConfigError(f"{where}: one_axis.axes has '{axis}'; use "
                              f"{', '.join(STUDY_AXES)}.")
    for pair in spec.joint.pairs:
        if len(pair) != 2 or pair[0] == pair[1] or any(a not in STUDY_AXES for a in pair):
            raise ConfigError(f"{where}: joint.pairs entry {pair} must name two different "
                              f"axes among {', '.join(STUDY_AXES)}.")
    for grid in (spec.one_axis, spec.joint):
        for axis in STUDY_AXES:
            try:
                getattr(grid, axis).values()
            except ConfigError as e:
                raise ConfigError(f"{where}: {axis}: {e}") from None
        check_mu_range(getattr(grid, FRICTION_AXIS), where)
    f = spec.frame
    for name in ("lateral", "axial"):
        v = getattr(f, name)
        if len(v) != 3 or not np.linalg.norm(v) > 0:
            raise ConfigError(f"{where}: frame.{name} must be a non-zero [x, y, z] in the "
                              f"anatomy frame.")
    lateral, axial = unit(f.lateral), unit(f.axial)
    if abs(lateral @ axial) > 0.99:
        raise ConfigError(f"{where}: frame.lateral and frame.axial are (nearly) parallel; "
                          f"give two directions spanning the coronal plane.")
    if f.center_mm is not None and len(f.center_mm) != 3:
        raise ConfigError(f"{where}: frame.center_mm must be [x, y, z] (mm, anatomy frame).")
    if spec.robust.rounds < 1:
        raise ConfigError(f"{where}: robust.rounds must be at least 1.")
    for sample in spec.robust.samples:
        if len(sample) != 3:
            raise ConfigError(f"{where}: robust.samples entries are [a_mm, b_mm, alpha_deg], "
                              f"got {sample}.")
    return spec


def parse_axis_range(text: str) -> tuple[str, AxisRange]:
    """'a_mm=-5:10:2.5' -> ('a_mm', AxisRange(-5, 10, 2.5))."""
    try:
        axis, values = text.split("=")
        lo, hi, step = (float(v) for v in values.split(":"))
    except ValueError:
        raise ConfigError(f"--axis-range '{text}': write AXIS=LO:HI:STEP, e.g. "
                          f"a_mm=-15:15:2.5 (axes: {', '.join(AXES)}).") from None
    if axis not in STUDY_AXES:
        raise ConfigError(f"--axis-range '{text}': unknown axis '{axis}'; use one of "
                          f"{', '.join(STUDY_AXES)}.")
    r = AxisRange(lo, hi, step)
    try:
        r.values()
        if axis == FRICTION_AXIS:
            check_mu_range(r, "")
    except ConfigError as e:
        raise ConfigError(f"--axis-range '{text}': {e}") from None
    return axis, r


def check_mu_range(r: AxisRange, where: str) -> None:
    if r.lo < 0 or r.hi > 1:
        raise ConfigError(f"{where + ': ' if where else ''}mu runs {r.lo:g}..{r.hi:g}, outside "
                          "[0, 1]; wet hydrophilic coatings measure 0.01-0.1.")


def grid_points(spec: GridSpec) -> list[GridPoint]:
    """The nominal point, each one-axis sweep, then the joint lattices; no duplicates."""
    points, seen = [], set()

    def add(p: GridPoint):
        if p.key() not in seen:
            seen.add(p.key())
            points.append(p)

    add(GridPoint(0.0, 0.0, 0.0, "nominal"))
    for axis in spec.one_axis.axes:
        for v in getattr(spec.one_axis, axis).values():
            add(GridPoint(**{**dict.fromkeys(STUDY_AXES, 0.0), axis: v}, group=axis))
    for first, second in spec.joint.pairs:
        for u, v in itertools.product(getattr(spec.joint, first).values(),
                                      getattr(spec.joint, second).values()):
            values = {**dict.fromkeys(STUDY_AXES, 0.0), first: u, second: v}
            add(GridPoint(**values, group=f"{first}+{second}"))
    return points


@dataclasses.dataclass
class CoronalFrame:
    """ê_a, ê_b, n and the rotation centre c in frame A (m)."""
    e_a: np.ndarray
    e_b: np.ndarray
    n: np.ndarray
    c_A: np.ndarray
    center_name: str

    @classmethod
    def from_spec(cls, frame: PerturbationFrame, landmarks_A: dict) -> "CoronalFrame":
        e_b = unit(frame.axial)
        e_a = unit(np.asarray(frame.lateral, float) - (np.asarray(frame.lateral) @ e_b) * e_b)
        if frame.center_mm is not None:
            c, name = np.asarray(frame.center_mm, float) * MM, "center_mm"
        elif frame.center in landmarks_A:
            c, name = np.asarray(landmarks_A[frame.center], float), frame.center
        else:
            raise ConfigError(f"grid frame.center '{frame.center}' is not a landmark of the "
                              f"anatomy; use one of {', '.join(landmarks_A)} or give "
                              f"frame.center_mm.")
        return cls(e_a, e_b, np.cross(e_a, e_b), c, name)

    def X_AAp(self, a_mm: float, b_mm: float, alpha_deg: float) -> RigidTransform:
        R = RotationMatrix(AngleAxis(math.radians(alpha_deg), self.n))
        p = self.c_A - R.multiply(self.c_A) + (a_mm * self.e_a + b_mm * self.e_b) * MM
        return RigidTransform(R, p)

    def as_dict(self) -> dict:
        return {"lateral_A": self.e_a.round(9).tolist(), "axial_A": self.e_b.round(9).tolist(),
                "normal_A": self.n.round(9).tolist(), "center": self.center_name,
                "center_mm_A": (self.c_A / MM).round(6).tolist()}
