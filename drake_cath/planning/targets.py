"""`drake-cath plan --anatomy A.yaml --target RCCA`: a scenario made from defaults, with no
file to write. The tools, start insertion, robot, budgets, statics and verification are those
of the default LCCA scenario (models/scenarios/lcca_default.yaml); the goal is the target branch
DEFAULT_DEPTH_MM deep; the avoid regions are the target's siblings on the way
(goals.default_avoid), each entered DEFAULT_BEYOND_MM deep."""

from pathlib import Path
from typing import Optional

from drake_cath.anatomy.branches import branch_map
from drake_cath.anatomy.centerlines import MM_PER_UNIT
from drake_cath.anatomy.spec import load_anatomy_spec
from drake_cath.core.errors import PlanningError
from drake_cath.core.paths import HARDWARE_DIR
from drake_cath.core.tools import load_tool
from drake_cath.planning.goals import (
    DEFAULT_DEPTH_MM,
    BranchGoalSpec,
    default_avoid,
)
from drake_cath.planning.scenario import PlannerSettings, Scenario, validate_scenario
from drake_cath.statics.sqp import FastSqp

DEFAULT_TOOLS = ["radifocus_glidewire_035", "vertebral_catheter_5f"]
DEFAULT_INITIAL_INSERTION_MM = 12.5
DEFAULT_MAX_EXPLORED = 1500
DEFAULT_TIME_BUDGET_S = 1800.0
DEFAULT_VERIFY_WITH = "snopt"
# Its insertion axes re-grip (hardware/four_axis_robot.yaml), so the reach is the tools'.
DEFAULT_ROBOT = HARDWARE_DIR / "four_axis_robot.yaml"


def target_scenario(anatomy_yaml, target: str,
                    depth_mm: Optional[float] = None) -> Scenario:
    """The default scenario to a named branch of an anatomy; refuses, before planning, an
    anatomy without branch labels or without that branch."""
    anatomy_yaml = Path(anatomy_yaml).resolve()
    spec = load_anatomy_spec(anatomy_yaml)
    branches = branch_map(spec)
    if branches is None:
        raise PlanningError(
            f"--target {target}: the anatomy '{spec.name}' has no branch labels; give its "
            f"branches centrelines in {anatomy_yaml.name} (branches[].centerline or .curves, "
            f"with parent), or plan to a point with a scenario file (--scenario).")
    if not branches.has(target):
        raise PlanningError(f"--target {target}: the anatomy '{spec.name}' has no branch "
                            f"'{target}'; its labelled branches are "
                            f"{', '.join(branches.names)}.")
    if branches.line(target).parent is None:
        raise PlanningError(f"--target {target}: '{target}' is the root vessel, where the "
                            f"tools start; choose a branch of it.")
    n = len(DEFAULT_TOOLS)
    depth = DEFAULT_DEPTH_MM if depth_mm is None else depth_mm
    initial = spec.start.initial_insertion_mm or DEFAULT_INITIAL_INSERTION_MM
    scenario = Scenario(
        name=f"{spec.name}_{target}", anatomy=str(anatomy_yaml), tools=list(DEFAULT_TOOLS),
        initial_insertion_mm=[initial] * n,
        initial_rotation_deg=[0.0] * n,
        goal=BranchGoalSpec(target, [depth, None]),
        avoid=default_avoid(branches, target),
        robot=str(DEFAULT_ROBOT),
        planner=PlannerSettings(mode="guided", max_explored=DEFAULT_MAX_EXPLORED,
                                time_budget_s=DEFAULT_TIME_BUDGET_S,
                                actuated_tools=list(DEFAULT_TOOLS),
                                verify_with=DEFAULT_VERIFY_WITH),
        statics=FastSqp())
    return validate_scenario(scenario)


def tools_reach_mm(initial_insertion_mm: float) -> float:
    """How far along the lumen the innermost default tool can go: V(0) plus its travel."""
    return initial_insertion_mm + load_tool(DEFAULT_TOOLS[0]).travel_mm


def reach_check(anatomy_yaml, target: str, depth_mm: Optional[float] = None,
                scenario: Optional[Scenario] = None) -> str:
    """The goal's distance along the centrelines from the start against the tools' reach
    (the innermost tool's deepest insertion in `scenario`, default: the target scenario), as
    a warning line when it is beyond (the tools may still cut corners inside the aorta),
    else ''."""
    spec = load_anatomy_spec(anatomy_yaml)
    branches = branch_map(spec)
    depth = DEFAULT_DEPTH_MM if depth_mm is None else depth_mm
    scenario = scenario or target_scenario(anatomy_yaml, target, depth_mm)
    initial = scenario.initial_insertion_mm[0]
    start = [x * MM_PER_UNIT[spec.units] for x in spec.start.point]
    distance = branches.path_length_mm(start, target, depth)
    reach = scenario.max_segments(scenario.tool_specs())[0] * scenario.segment_length_mm
    if distance <= reach:
        return ""
    return (f"the goal ({depth:g} mm into {target}) is {distance:.1f} mm along the "
            f"centrelines from the start, beyond the tools' reach of {reach:.1f} mm (initial "
            f"insertion {initial:g} + travel {reach - initial:g}): only a path cutting corners "
            f"can reach it; lower --depth-mm, or set start.initial_insertion_mm (or a nearer "
            f"start) in {Path(anatomy_yaml).name}.")
