"""A planning scenario (models/scenarios/*.yaml): the anatomy, the tools, where they start and
how the planner and the statics run. Loaded with pydrake's yaml_load_typed, so a misspelt key
is an error that names the file and the field. The statics backend is a tagged choice, as in
Drake's examples/hardware_sim: `statics: !FastSqp {max_iterations: 200}`, `!Snopt {}` or
`!Ipopt {}` (untagged: Snopt).

Lengths are in mm and angles in degrees here (the YAML's units); `build_statics` turns them
into the SI statics. Paths (the anatomy YAML, tool YAMLs) are relative to the scenario file.

Step sizes left at null are derived from the task and the tools (see `derived_steps`):
- insertion ΔM: the largest whole number of segments whose length is at most 2ε, so a tip
  advancing along a vessel cannot step over the goal ball of radius ε;
- rotation Δθ: ε divided by the lateral offset of the innermost pre-bent tip from its axis,
  so one rotation step sweeps the tip by about ε.
"""

import dataclasses
import math
from pathlib import Path
from typing import Optional, Union

import numpy as np

from drake_cath.core.config import check_positive, load_typed
from drake_cath.core.errors import ConfigError
from drake_cath.core.kinematics import ChainState
from drake_cath.core.robot import INSERTION, Robot, load_robot, resolve_robot_path
from drake_cath.core.tools import (
    ToolSpec,
    check_friction_coefficient,
    load_shelf,
    load_tool,
    resolve_shelf_path,
    segment_properties,
)
from drake_cath.core.units import MM
from drake_cath.planning.goals import BranchAvoidSpec, BranchGoalSpec
from drake_cath.planning.friction_settings import FrictionSettings, friction_model
from drake_cath.statics.program import Ipopt, Snopt
from drake_cath.statics.sqp import FastSqp
from drake_cath.statics.telescoping import BACKENDS, TelescopingStatics, backend_named

PLANNER_MODES = ("paper", "guided")
SOLVERS = tuple(backend.name for backend in BACKENDS)
REFERENCE_SOLVERS = (Snopt.name, Ipopt.name)


@dataclasses.dataclass
class PlannerSettings:
    # paper: the contact-aware RRT of Algorithm 1; guided: geodesic-guided motion primitives.
    mode: str = "paper"
    # Budget of explored configurations (statics solves); the paper explored 100.
    max_explored: int = 100
    # Wall-clock budget of the run, the planning and the verification together
    # (planning.budget).
    time_budget_s: float = 900.0
    seed: int = 0
    # ΔM (segments) and Δθ (deg) of STEER and of the primitives; null derives them.
    step_segments: Optional[int] = None
    step_rotation_deg: Optional[float] = None
    # Tools the planner may move, by name; empty means the innermost tool only (the paper
    # actuated only the guidewire).
    actuated_tools: list[str] = dataclasses.field(default_factory=list)
    # A reference solver (snopt | ipopt) that must reproduce every step of the plan: a move
    # it lands elsewhere on is multi-stable, so it is discarded and the search goes on.
    # null: the plan is checked by the planning solver only.
    verify_with: Optional[str] = None
    # Plans the reference may reject before planning gives up.
    max_verify_rounds: int = 8
    # The robot's force limits (planning/force_limits.py): a move whose push or torque exceeds
    # an axis's limit, or whose push would buckle the free length, is rejected. auto: on when
    # the robot YAML gives its axes' limits; on: required (an error without them); off.
    force_limits: str = "auto"
    # Wall friction μ for those checks and the plan's forces; null: each tool's coating.
    friction_coefficient: Optional[float] = None


@dataclasses.dataclass
class Scenario:
    name: str = ""
    anatomy: str = ""  # anatomy YAML, relative to this file
    tools: list[str] = dataclasses.field(default_factory=list)  # names or paths, innermost first
    # A tool shelf (models/tools/shelves/*.yaml, or a bare name there) to choose the pair from,
    # instead of `tools` or beside them (planning.shelf; `drake-cath plan --tools auto`).
    shelf: Optional[str] = None
    segment_length_mm: float = 1.25
    initial_insertion_mm: list[float] = dataclasses.field(default_factory=lambda: [12.5, 12.5])
    initial_rotation_deg: list[float] = dataclasses.field(default_factory=list)
    # The robot's insertion stroke per tool from V(0) (mm); empty uses each tool's travel_mm.
    travel_mm: list[float] = dataclasses.field(default_factory=list)
    # Optional override of the anatomy's target, in the anatomy frame A (mm), and its ε.
    target_mm: Optional[list[float]] = None
    target_tolerance_mm: Optional[float] = None
    # The branch form of the goal and the avoid regions (drake_cath.planning.goals); null
    # keeps the anatomy's target point and avoid spheres (the paper's form).
    goal: Optional[BranchGoalSpec] = None
    avoid: Optional[list[BranchAvoidSpec]] = None
    planner: PlannerSettings = dataclasses.field(default_factory=PlannerSettings)
    # The robot that will run the plan (hardware/*.yaml, relative to this file): the planner
    # moves only its degrees of freedom, each tool's insertion and rotation separately, and
    # the plan records it. null: planner.actuated_tools, both degrees of freedom of each.
    robot: Optional[str] = None
    # The statics backend (statics.telescoping.Backend, spelt out for yaml_load_typed).
    statics: Union[Snopt, Ipopt, FastSqp] = dataclasses.field(default_factory=Snopt)
    # Wall friction in the shapes (planning/friction_settings.py); null: frictionless.
    friction: Optional[FrictionSettings] = None
    description: str = ""

    # Set by load_scenario.
    path: str = ""

    @property
    def base_dir(self) -> Path:
        return Path(self.path).resolve().parent if self.path else Path.cwd()

    def anatomy_path(self) -> Path:
        return (self.base_dir / self.anatomy).resolve()

    def _beside_or(self, name: Optional[str], resolve_by_name) -> Optional[Path]:
        """`name` as a file beside the scenario, else as `resolve_by_name` finds it."""
        if not name:
            return None
        relative = self.base_dir / name
        return relative.resolve() if relative.is_file() else resolve_by_name(name)

    def shelf_path(self) -> Optional[Path]:
        return self._beside_or(self.shelf, resolve_shelf_path)

    def tool_specs(self) -> list[ToolSpec]:
        """The tools, innermost first, each YAML read once per scenario (and its copies)."""
        key = (str(self.base_dir), tuple(self.tools))
        cached = getattr(self, "_tool_specs", None)
        if cached is None or cached[0] != key:
            specs = []
            for name in self.tools:
                relative = self.base_dir / name
                specs.append(load_tool(relative if relative.suffix and relative.exists()
                                       else name))
            cached = self._tool_specs = (key, specs)
        return cached[1]

    def robot_path(self) -> Optional[Path]:
        return self._beside_or(self.robot, resolve_robot_path)

    def robot_spec(self) -> Optional[Robot]:
        """The robot, its YAML read once per scenario (and its copies); None without one."""
        path = self.robot_path()
        cached = getattr(self, "_robot", None)
        if cached is None or cached[0] != path:
            cached = self._robot = (path, load_robot(path) if path is not None else None)
        return cached[1]

    @property
    def segment_length_m(self) -> float:
        return self.segment_length_mm * MM

    def initial_segments(self) -> list[int]:
        return [int(round(d / self.segment_length_mm)) for d in self.initial_insertion_mm]

    def initial_rotations_rad(self) -> list[float]:
        rotations = self.initial_rotation_deg or [0.0] * len(self.tools)
        return [math.radians(r) for r in rotations]

    def travel_segments(self, tools: list[ToolSpec]) -> list[int]:
        travel = list(self.travel_mm or [t.travel_mm for t in tools])
        robot = self.robot_spec()
        if robot is not None:  # a robot's stage strokes from V(0) bound the insertions
            for _, axis in robot.axes():
                names = [t.name for t in tools]
                if axis.dof == INSERTION and axis.tool in names:
                    j = names.index(axis.tool)
                    if axis.regrip is None:
                        travel[j] = min(travel[j], axis.travel - axis.position_at_start)
                        continue
                    # A re-gripping axis: the tool's insertion limit, not the stage, bounds it.
                    deepest = min(axis.regrip.max_insertion_mm, tools[j].length_mm)
                    reach = deepest - self.initial_insertion_mm[j]
                    travel[j] = min(self.travel_mm[j], reach) if self.travel_mm else reach
        return [int(math.floor(t / self.segment_length_mm + 1e-9)) for t in travel]

    def max_segments(self, tools: list[ToolSpec]) -> list[int]:
        """Each tool's deepest insertion, in segments. A tool's travel is the robot's stroke
        from V(0): the carriage starts at its proximal end with V(0) inserted
        (hardware/paper_guidewire_robot.yaml), so M_j ∈ [M_j(0), M_j(0) + T/l]."""
        return [m + t for m, t in zip(self.initial_segments(), self.travel_segments(tools))]

    def actuated_indices(self, tools: list[ToolSpec]) -> list[int]:
        """The tools the planner moves: planner.actuated_tools (empty: the innermost only, the
        paper's), or with a robot the tools it drives (those of actuated_tools, when given:
        a tool the robot does not drive stays at V(0) whatever actuated_tools says)."""
        names = [t.name for t in tools]
        robot = self.robot_spec()
        if robot is not None:
            wanted = self.planner.actuated_tools or names
            return [j for j, n in enumerate(names) if n in robot.tools() and n in wanted]
        if not self.planner.actuated_tools:
            return [0]
        return [names.index(n) for n in self.planner.actuated_tools]

    def driven_indices(self, tools: list[ToolSpec], dof: str) -> list[int]:
        """The actuated tools whose `dof` (insertion | rotation) the planner moves."""
        robot = self.robot_spec()
        return [j for j in self.actuated_indices(tools)
                if robot is None or robot.drives(tools[j].name, dof)]


def load_scenario(path) -> Scenario:
    """Loads and checks a scenario YAML; raises ConfigError naming the problem and the fix."""
    path = Path(path)
    try:
        scenario = load_typed(Scenario, path, what="scenario")
    except ConfigError as e:
        if "['solver']" not in str(e) and "for 'statics'" not in str(e):
            raise
        raise ConfigError(f"{e} The statics backend is chosen by a tag: 'statics: "
                          f"!FastSqp {{}}' (or !Snopt {{}}, !Ipopt {{}}).") from None
    scenario.path = str(path.resolve())
    if not scenario.name:
        scenario.name = path.stem
    validate_scenario(scenario)
    return scenario


def with_overrides(scenario: Scenario, mode=None, seed=None, solver=None, max_explored=None,
                   time_budget_s=None, verify_with=None, robot=None) -> Scenario:
    """A checked copy of the scenario with the given settings replaced (None keeps one).
    `solver` names a backend (snopt | ipopt | fast): the scenario's own when it has that name
    (with its options), else that backend's defaults. `robot` is a robot YAML relative to the
    current directory (or a name in hardware/)."""
    s = dataclasses.replace(scenario, planner=dataclasses.replace(scenario.planner),
                            statics=dataclasses.replace(scenario.statics))
    if hasattr(scenario, "_tool_specs"):
        s._tool_specs = scenario._tool_specs
    if mode is not None:
        s.planner.mode = mode
    if seed is not None:
        s.planner.seed = int(seed)
    if solver is not None and solver != s.statics.name:
        try:
            s.statics = backend_named(solver)
        except ValueError as e:
            raise ConfigError(f"{s.path or s.name}: {e}.") from None
    if max_explored is not None:
        s.planner.max_explored = int(max_explored)
    if time_budget_s is not None:
        s.planner.time_budget_s = float(time_budget_s)
    if verify_with is not None:
        s.planner.verify_with = None if verify_with == "none" else verify_with
    if robot is not None:
        s.robot = str(Path(robot).resolve()) if Path(robot).is_file() else str(robot)
    return validate_scenario(s)


def validate_scenario(s: Scenario) -> Scenario:
    where = s.path or s.name
    if not s.anatomy:
        raise ConfigError(f"{where}: missing 'anatomy' (the anatomy YAML, relative to the "
                          f"scenario file, e.g. ../anatomy/arch_type1.yaml).")
    if not s.anatomy_path().is_file():
        raise ConfigError(f"{where}: anatomy file not found: {s.anatomy_path()} (from "
                          f"'anatomy: {s.anatomy}'); the path is relative to the scenario file.")
    if s.shelf:
        load_shelf(s.shelf_path())
    if not s.tools and not s.shelf:
        raise ConfigError(f"{where}: 'tools' is empty; list the tools innermost first, e.g. "
                          f"[radifocus_glidewire_035, glidecath_5f], or name a shelf "
                          f"('shelf: default').")
    n = len(s.tools) or 2  # a shelf's pairs are a wire and a catheter
    if not s.segment_length_mm > 0:
        raise ConfigError(f"{where}: 'segment_length_mm' must be positive (the paper uses 1.25).")
    if len(s.initial_insertion_mm) != n:
        raise ConfigError(f"{where}: 'initial_insertion_mm' has {len(s.initial_insertion_mm)} "
                          f"entries for {n} tools; give one insertion (mm) per tool.")
    if s.initial_rotation_deg and len(s.initial_rotation_deg) != n:
        raise ConfigError(f"{where}: 'initial_rotation_deg' has {len(s.initial_rotation_deg)} "
                          f"entries for {n} tools; give one rotation (deg) per tool, or none.")
    if s.travel_mm and (len(s.travel_mm) != n or min(s.travel_mm) < 0):
        raise ConfigError(f"{where}: 'travel_mm' needs one non-negative stroke (mm) per tool, "
                          f"or none to use the tools' own travel_mm.")
    for d in s.initial_insertion_mm:
        m = d / s.segment_length_mm
        if d <= 0 or abs(m - round(m)) > 1e-6:
            raise ConfigError(f"{where}: initial insertion {d} mm is not a positive whole number "
                              f"of {s.segment_length_mm} mm segments.")
    p = s.planner
    if p.mode not in PLANNER_MODES:
        raise ConfigError(f"{where}: planner.mode '{p.mode}' is unknown; use one of "
                          f"{', '.join(PLANNER_MODES)}.")
    if p.max_explored < 1 or not p.time_budget_s > 0:
        raise ConfigError(f"{where}: planner.max_explored and planner.time_budget_s must be "
                          f"positive.")
    if p.step_segments is not None and p.step_segments < 1:
        raise ConfigError(f"{where}: planner.step_segments must be at least 1.")
    if p.step_rotation_deg is not None and not 0 < p.step_rotation_deg <= 180:
        raise ConfigError(f"{where}: planner.step_rotation_deg must be in (0, 180].")
    if p.verify_with is not None and p.verify_with not in REFERENCE_SOLVERS:
        raise ConfigError(f"{where}: planner.verify_with '{p.verify_with}' is not a reference "
                          f"solver; use one of {', '.join(REFERENCE_SOLVERS)}, or null.")
    if p.max_verify_rounds < 1:
        raise ConfigError(f"{where}: planner.max_verify_rounds must be at least 1.")
    if p.force_limits not in ("auto", "on", "off"):
        raise ConfigError(f"{where}: planner.force_limits must be auto, on or off, got "
                          f"{p.force_limits!r}.")
    if p.friction_coefficient is not None:
        check_friction_coefficient(p.friction_coefficient,
                                   f"{where}: planner.friction_coefficient")
    if not isinstance(s.statics, BACKENDS):
        raise ConfigError(f"{where}: statics {s.statics!r} is not a statics backend; use one "
                          f"of {', '.join('!' + b.__name__ for b in BACKENDS)}.")
    if isinstance(s.statics, FastSqp):
        check_positive(f"{where}: statics !FastSqp", **dataclasses.asdict(s.statics))
    if not s.tools:  # the shelf's pairs are checked as each is planned
        return s
    tools = s.tool_specs()
    friction_model(s.friction, tools, s.segment_length_m, where)  # its errors, at load
    names = [t.name for t in tools]
    unknown = [a for a in p.actuated_tools if a not in names]
    if unknown:
        raise ConfigError(f"{where}: planner.actuated_tools {unknown} are not among the "
                          f"scenario's tools {names}.")
    robot = s.robot_spec()
    if robot is not None:
        missing = [t for t in robot.tools() if t not in names]
        if missing:
            raise ConfigError(f"{where}: the robot {robot.path} drives {missing}, which are not "
                              f"among the scenario's tools {names}; choose a robot for these "
                              "tools (robot: hardware/<robot>.yaml).")
    if s.target_mm is not None and len(s.target_mm) != 3:
        raise ConfigError(f"{where}: target_mm must be [x, y, z] in the anatomy frame (mm).")
    return s


def tip_offset_m(tool: ToolSpec, segment_length_m: float) -> float:
    """Lateral distance of the unloaded tip from the straight body's axis (0 if straight)."""
    m = max(1, int(math.ceil(sum(t.length_mm for t in tool.tip_sections) * MM
                             / segment_length_m)) + 1)
    _, rest = segment_properties(tool, m, segment_length_m)
    chain = ChainState(rest, segment_length_m, np.zeros(3), np.eye(3))
    return float(np.hypot(*chain.p_W[-1, :2]))


def derived_steps(scenario: Scenario, tools: list[ToolSpec], tolerance_m: float):
    """(ΔM in segments, Δθ in rad): the scenario's values, or the derived ones (module doc)."""
    l = scenario.segment_length_m
    step_m = scenario.planner.step_segments
    if step_m is None:
        step_m = max(1, int(math.floor(2 * tolerance_m / l + 1e-9)))
    if scenario.planner.step_rotation_deg is not None:
        step_theta = math.radians(scenario.planner.step_rotation_deg)
    else:
        offset = tip_offset_m(tools[0], l)
        step_theta = min(math.pi / 4, tolerance_m / offset) if offset > 1e-9 else math.pi / 4
    return int(step_m), float(step_theta)


def build_statics(scenario: Scenario, anatomy, tools: Optional[list[ToolSpec]] = None):
    """The telescoping statics of the scenario's tools from the anatomy's start pose."""
    tools = tools if tools is not None else scenario.tool_specs()
    friction = friction_model(scenario.friction, tools, scenario.segment_length_m,
                              scenario.path or scenario.name)
    return TelescopingStatics(tools, scenario.segment_length_m, anatomy.p_WB, anatomy.R_WB,
                              anatomy.lumen, solver=scenario.statics, friction=friction)
