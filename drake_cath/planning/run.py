"""From a scenario to a plan: load the anatomy and tools, build the statics and the planner of
the chosen mode, plan, and turn the result into the plan file and the explored tree.

Used by `drake-cath plan`, the plan benchmark and anyone who plans from Python:

    outcome = plan_scenario(load_scenario("models/scenarios/lcca_default.yaml"))
    outcome.plan.write("out/plan.json")
"""

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np

import drake_cath
from drake_cath.core.errors import ConfigError, PlanningError
from drake_cath.core.plan_file import Plan, PlanStep
from drake_cath.planning.planner import (MAX_PENETRATION_M, PlanningResult, SearchSpace, Task,
                                         iter_replay, replay_steps)
from drake_cath.planning.scenario import Scenario, build_statics, validate_scenario
from drake_cath.statics.telescoping import backend_named

MM = 1e-3
# A step reproduces when every node of the reference's shape is this close to the plan's:
# the replay tolerance of the planner issue (the plan's tips to <= 0.1 mm).
AGREEMENT_M = 0.1 * MM


@dataclasses.dataclass
class PlanOutcome:
    scenario: Scenario
    anatomy: object
    statics: object
    task: Task
    space: SearchSpace
    result: PlanningResult
    plan: Plan
    mode: str
    seed: int

    def tree_dict(self) -> dict:
        return tree_dict(self.result, self.plan)


def with_overrides(scenario: Scenario, mode=None, seed=None, solver=None, max_explored=None,
                   time_budget_s=None, verify_with=None) -> Scenario:
    """The scenario with these settings replaced. `solver` names a backend (snopt | ipopt |
    fast): the scenario's own when it has that name (with its options), else the default."""
    s = dataclasses.replace(scenario, planner=dataclasses.replace(scenario.planner),
                            statics=dataclasses.replace(scenario.statics))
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
    return validate_scenario(s)


def tools_reach_m(scenario: Scenario, tools) -> float:
    """How far along the lumen from the start any tool's tip can get: its deepest insertion
    (a tool's centreline is a path through the lumen from the start)."""
    return max(scenario.max_segments(tools)) * scenario.segment_length_m


def field_reach_m(scenario: Scenario, tools) -> float:
    """The reach the anatomy's smooth field is built to. Beyond it the field reads 'outside
    the wall', so a tool pushed past it meets a wall that is not in the mesh: on the stEVE
    tree (tools to 145 mm, default reach 120 mm) the catheter's tip stopped at it inside the
    LCCA and every push folded the tools (solve failures). The default reach covers the
    bundled tools' travel from the start (and the generated arches' tools, 112.5 mm); tools
    that reach farther get a field to their reach plus the same margin."""
    from drake_cath.anatomy.anatomy import REACH_MARGIN_M, default_reach_m
    reach = tools_reach_m(scenario, tools)
    default = default_reach_m()
    return default if reach <= default else reach + REACH_MARGIN_M


def load_scenario_anatomy(scenario: Scenario, X_AAp=None):
    from drake_cath.anatomy.anatomy import load_anatomy
    return load_anatomy(scenario.anatomy_path(), X_AAp,
                        reach_m=field_reach_m(scenario, scenario.tool_specs()))


def make_planner(scenario: Scenario, anatomy, statics, task: Task, space: SearchSpace,
                 progress: Optional[Callable] = None):
    p = scenario.planner
    common = dict(max_explored=p.max_explored, time_budget_s=p.time_budget_s, seed=p.seed,
                  progress=progress)
    if p.mode == "paper":
        from drake_cath.planning.rrt import PaperRRT
        return PaperRRT(statics, task, space, **common)
    from drake_cath.planning.guided import GuidedSearch, build_geodesic
    return GuidedSearch(statics, task, space, geodesic=build_geodesic(task, anatomy, statics,
                                                                      space), **common)


def prepare(scenario: Scenario, anatomy=None):
    """(anatomy, tools, statics, task, space) of a scenario, with the target checked."""
    anatomy = anatomy if anatomy is not None else load_scenario_anatomy(scenario)
    tools = scenario.tool_specs()
    check_field_reach(scenario, anatomy, tools)
    statics = build_statics(scenario, anatomy, tools)
    task = Task.from_anatomy(anatomy, scenario)
    task.check_target(tools[0].radius_m)
    space = SearchSpace.from_scenario(scenario, tools, task.tolerance_m)
    return anatomy, tools, statics, task, space


def check_field_reach(scenario: Scenario, anatomy, tools):
    """Refuses, before any solve, an anatomy whose smooth field stops short of the tools'
    reach (one loaded without the scenario's reach): the tools would meet a wall that is not
    in the mesh at the field's edge."""
    field_reach = anatomy.field_region_A()[2]
    reach = tools_reach_m(scenario, tools)
    if field_reach < reach:
        raise PlanningError(
            f"the anatomy's smooth field reaches {field_reach / MM:.1f} mm from the start, but "
            f"the tools reach {reach / MM:.1f} mm (initial insertion + travel); beyond the "
            f"field they would meet a wall that is not in the mesh. Load the anatomy with "
            f"planning.run.load_scenario_anatomy (or reach_m >= "
            f"{field_reach_m(scenario, tools) / MM:.1f} mm).")


def plan_scenario(scenario: Scenario, anatomy=None, progress: Optional[Callable] = None,
                  on_ready: Optional[Callable] = None) -> PlanOutcome:
    anatomy, tools, statics, task, space = prepare(scenario, anatomy)
    planner = make_planner(scenario, anatomy, statics, task, space, progress)
    if on_ready is not None:
        on_ready(planner)
    result = planner.plan()
    verification = None
    if scenario.planner.verify_with is not None:
        reference = build_statics(with_overrides(scenario, solver=scenario.planner.verify_with),
                                  anatomy, tools)
        result, verification = verify_plan(planner, result, reference,
                                           scenario.planner.max_verify_rounds)
    plan = make_plan(scenario, anatomy, tools, statics, task, space, result)
    if verification is not None:
        plan.extra["verification"] = verification
    return PlanOutcome(scenario, anatomy, statics, task, space, result, plan,
                       scenario.planner.mode, scenario.planner.seed)


def verify_plan(planner, result: PlanningResult, reference, max_rounds: int):
    """Replays the plan with the `reference` statics, step by step from V(0) as the real wire
    moves; the first move whose shape it puts more than AGREEMENT_M from the plan's (or that
    it fails) is multi-stable: it is discarded from the tree and the search goes on, for at
    most `max_rounds` rejected plans. Returns the last result and a record of the rounds."""
    rounds, spent_s, agreed = [], 0.0, False
    while result.reached and len(rounds) < max_rounds:
        started = time.perf_counter()
        path = result.path()
        disagreement = first_disagreement(reference, path)
        replay_s = time.perf_counter() - started
        spent_s += replay_s
        planner.pause(replay_s)
        if disagreement is None:
            agreed = True
            break
        k, why = disagreement
        rounds.append({"step": k, "segments": list(path[k].segments),
                       "rotation_deg": [round(math.degrees(t), 6)
                                        for t in path[k].rotations_rad], "why": why})
        if k == 0:  # V(0) itself: nothing to search around
            break
        planner.discard_move(path[k - 1].key, path[k].key)
        result = planner.resume()
    return result, {"solver": reference.solver_name, "agreed": agreed,
                    # Each replay either agreed (the last) or discarded a move.
                    "tolerance_mm": AGREEMENT_M / MM, "plans_replayed": len(rounds) + agreed,
                    "discarded_moves": rounds, "seconds": round(spent_s, 3)}


def first_disagreement(reference, path) -> Optional[tuple[int, str]]:
    """(step, why) of the first plan step the reference solver does not reproduce within
    AGREEMENT_M at every node, each step moved to from its own previous shape; None if all
    agree."""
    replay = iter_replay(reference, [n.segments for n in path], [n.rotations_rad for n in path])
    for k, (node, r) in enumerate(zip(path, replay)):
        if not r.success:
            return k, f"{reference.solver_name} failed: {r.status}"
        n = max(node.segments) + 1
        gap = float(np.max(np.linalg.norm(r.p_W[:n] - node.result.p_W[:n], axis=1)))
        if gap > AGREEMENT_M:
            return k, f"{reference.solver_name} lands {gap / MM:.3f} mm away"
    return None


def _mm(v) -> list[float]:
    return [round(float(x) / MM, 6) for x in v]


def make_plan(scenario: Scenario, anatomy, tools, statics, task: Task, space: SearchSpace,
              result: PlanningResult) -> Plan:
    """The plan file of the tree path to the goal (or, unreached, to the best node)."""
    l_mm = scenario.segment_length_mm
    path = result.path()
    steps = [PlanStep(segments=list(n.segments),
                      insertion_mm=[round(m * l_mm, 9) for m in n.segments],
                      rotation_deg=[round(math.degrees(t), 9) for t in n.rotations_rad],
                      tip_mm=_mm(n.tip_W), energy_J=float(n.result.energy_J),
                      contacts=int(len(n.result.contact_nodes))) for n in path]
    X_WA = anatomy.X_WAp.GetAsMatrix4().copy()
    X_WA[:3, 3] /= MM
    end = path[-1]
    miss = None if result.reached else best_tip_miss(task, result.best.tip_W)
    plan = Plan(
        segment_length_mm=l_mm,
        tools=[{"name": t.name, "kind": t.kind, "outer_diameter_mm": t.outer_diameter_mm,
                "travel_mm": t.travel_mm} for t in tools],
        anatomy={"mesh": str(anatomy.spec.mesh_path()), "sha256": anatomy.sha256,
                 "X_WA": X_WA.round(9).tolist(), "name": anatomy.spec.name,
                 "yaml": str(scenario.anatomy_path())},
        start={"point_mm": _mm(statics.p_WB),
               "direction": [round(float(x), 9) for x in statics.R_WB[:, 2]],
               "bend_reference": [round(float(x), 9) for x in statics.R_WB[:, 0]]},
        goal={"target_mm": _mm(task.p_W_target), "tolerance_mm": task.tolerance_m / MM,
              "avoid": [{"name": a.name, "center_mm": _mm(a.center_W),
                         "radius_mm": a.radius_m / MM} for a in task.avoid]},
        steps=steps,
        result={"reached": result.reached, "tip_error_mm": round(end.distance_m / MM, 6),
                "explored": result.explored, "planning_s": round(result.planning_s, 3),
                "tree_nodes": len(result.nodes), "stop_reason": result.stop_reason,
                "tree_path_steps": len(result.path(result.goal or result.best)),
                "shortcut_solves": result.shortcut_solves,
                "best_tip_distance_mm": round(result.best.distance_m / MM, 6)},
        provenance={"version": drake_cath.__version__, "seed": scenario.planner.seed,
                    "solver": statics.solver_name, "mode": scenario.planner.mode,
                    "scenario": scenario.path},
        extra={"max_penetration_mm": round(max(n.penetration_m for n in path) / MM, 6),
               "penetration_limit_mm": MAX_PENETRATION_M / MM,
               "planner": {"step_segments": space.step_segments,
                           "step_rotation_deg": round(math.degrees(space.step_rotation_rad), 6),
                           "max_explored": scenario.planner.max_explored,
                           "time_budget_s": scenario.planner.time_budget_s,
                           "actuated_tools": [tools[j].name for j in space.actuated],
                           "segments_max": list(space.segments_max)}})
    if miss is not None:
        plan.extra["miss"] = miss
    return plan


def tree_dict(result: PlanningResult, plan: Plan) -> dict:
    """The explored tree: every node kept, and every configuration tried (with why it was
    rejected), in mm and degrees."""
    path = {n.index for n in result.path(result.goal or result.best)}
    return {
        "format": "drake_cath.tree/1",
        "units": {"length": "mm", "angle": "deg"},
        "mode": plan.provenance.get("mode"), "seed": plan.provenance.get("seed"),
        "reached": result.reached, "stop_reason": result.stop_reason,
        "target_mm": plan.goal["target_mm"], "tolerance_mm": plan.goal["tolerance_mm"],
        "nodes": [{"id": n.index, "parent": n.parent, "segments": list(n.segments),
                   "rotation_deg": [round(math.degrees(t), 6) for t in n.rotations_rad],
                   "tip_mm": _mm(n.tip_W), "distance_mm": round(n.distance_m / MM, 6),
                   "penetration_mm": round(n.penetration_m / MM, 6),
                   "on_path": n.index in path, "discarded": n.index in result.discarded}
                  for n in result.nodes],
        "attempts": [{"parent": a.parent, "segments": list(a.segments),
                      "rotation_deg": [round(math.degrees(t), 6) for t in a.rotations_rad],
                      "accepted": a.accepted, "reason": a.reason, "node": a.node,
                      "tip_mm": None if a.tip_W is None else _mm(a.tip_W)}
                     for a in result.attempts],
    }


def write_tree(result: PlanningResult, plan: Plan, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(tree_dict(result, plan), indent=1))
    return path


def best_tip_miss(task: Task, p_tip_W: np.ndarray) -> Optional[dict]:
    """How a tip that did not reach missed the goal ball, by the exact distance d to the
    wall. Every point within ε of the target q is between d(q) - ε and d(q) + ε from the wall
    (d is 1-Lipschitz). A tip near q (within d(q) + ε: the ball of radius d(q) about q is
    lumen) whose d is outside that band is beside the target: inserting further or less does
    not bring it in. None when the task has no exact distance (analytic lumens)."""
    if task.exact_signed_distance is None:
        return None
    eps, q = task.tolerance_m, task.p_W_target
    d_tip, d_target = (float(task.exact_signed_distance(p)[0]) for p in (p_tip_W, q))
    low, high = max(d_target - eps, 0.0), d_target + eps
    near = float(np.linalg.norm(p_tip_W - q)) <= d_target + eps
    return {"tip_wall_distance_mm": round(d_tip / MM, 6),
            "goal_wall_distance_mm": [round(low / MM, 6), round(high / MM, 6)],
            "beside_target": bool(near and not low <= d_tip <= high)}


def plan_controls(plan: Plan):
    """(segments per step, rotations in rad per step) of a plan file."""
    return ([list(s.segments) for s in plan.steps],
            [[math.radians(t) for t in s.rotation_deg] for s in plan.steps])


def explored_tips_mm(result: PlanningResult) -> np.ndarray:
    return result.explored_tips_W() / MM


def cross_check(outcome: PlanOutcome, solver: str) -> dict:
    """The plan's steps replayed from V(0) with another statics solver (the reference SNOPT
    or IPOPT behind the fast path): how far its tips land from the plan's, and whether
    every step solved and still ends within the tolerance."""
    scenario = with_overrides(outcome.scenario, solver=solver)
    statics = build_statics(scenario, outcome.anatomy, scenario.tool_specs())
    segments, rotations = plan_controls(outcome.plan)
    results = replay_steps(statics, segments, rotations)
    solved = [r for r in results if r.success]
    planned = np.array([s.tip_mm for s in outcome.plan.steps[: len(solved)]]) * MM
    replayed = np.array([r.p_tip_W for r in solved])
    deviation = float(np.max(np.linalg.norm(replayed - planned, axis=1))) if solved else math.nan
    end = float(np.linalg.norm(solved[-1].p_tip_W - outcome.task.p_W_target)) if solved \
        else math.nan
    return {"solver": solver, "steps_solved": len(solved), "steps": len(segments),
            "max_tip_deviation_mm": round(deviation / MM, 6),
            "tip_error_mm": round(end / MM, 6),
            "reached": len(solved) == len(segments) and end < outcome.task.tolerance_m}
