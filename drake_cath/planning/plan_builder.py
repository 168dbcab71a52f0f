"""The one place a plan file is made: from a planner's tree path (`make_plan`) or from a
given control sequence solved step by step (`plan_from_controls`). Both write the same
header (tools, anatomy, start, goal), steps and provenance, in the file's units (mm, deg)."""

import math
from typing import Optional, Sequence

import numpy as np

import drake_cath
from drake_cath.core.errors import PlanningError
from drake_cath.core.plan_file import Plan, PlanStep
from drake_cath.core.regrip import record_stages
from drake_cath.core.units import MM
from drake_cath.planning.force_limits import build_force_limits
from drake_cath.planning.plan_forces import limits_record, plan_forces
from drake_cath.planning.planner import (
    MAX_PENETRATION_M,
    PlanningResult,
    SearchSpace,
    Task,
    replay_steps,
)


def mm_list(v, decimals: Optional[int] = 6) -> list[float]:
    return [float(x) / MM if decimals is None else round(float(x) / MM, decimals) for x in v]


def plan_header(anatomy, statics, task: Task, anatomy_yaml: Optional[str] = None) -> dict:
    """The fields that describe the set-up: segment length, tools, anatomy, start and goal."""
    X_WA = anatomy.X_WAp.GetAsMatrix4().copy()
    X_WA[:3, 3] /= MM
    header_anatomy = {"mesh": str(anatomy.spec.mesh_path()), "sha256": anatomy.sha256,
                      "X_WA": X_WA.round(9).tolist(), "name": anatomy.spec.name}
    if anatomy_yaml is not None:
        header_anatomy["yaml"] = anatomy_yaml
    return dict(
        segment_length_mm=statics.l / MM,
        tools=[{"name": t.name, "kind": t.kind, "outer_diameter_mm": t.outer_diameter_mm,
                "travel_mm": t.travel_mm} for t in statics.tools],
        anatomy=header_anatomy,
        start={"point_mm": mm_list(statics.p_WB),
               "direction": [round(float(x), 9) for x in statics.R_WB[:, 2]],
               "bend_reference": [round(float(x), 9) for x in statics.R_WB[:, 0]]},
        goal=task.goal_record())


def plan_step(segments, rotations_rad, result, segment_length_mm: float,
              tip_decimals: Optional[int] = 6) -> PlanStep:
    return PlanStep(segments=[int(m) for m in segments],
                    insertion_mm=[round(m * segment_length_mm, 9) for m in segments],
                    rotation_deg=[round(math.degrees(t), 9) for t in rotations_rad],
                    tip_mm=mm_list(result.p_tip_W, tip_decimals), energy_J=float(result.energy_J),
                    contacts=int(len(result.contact_nodes)))


def provenance(statics, mode: str, seed=None, scenario_path: Optional[str] = None) -> dict:
    out = {"version": drake_cath.__version__, "seed": seed, "solver": statics.solver_name,
           "mode": mode, "scenario": scenario_path}
    friction = getattr(statics, "friction", None)
    if friction is not None and friction.active:  # the shapes were solved with friction
        out["friction"] = {"mu": list(friction.mu), "slip_mm": round(friction.slip_m / MM, 9),
                           "model": "lagged IPC friction (Li et al. 2020)"}
    return out


def make_plan(setup, result: PlanningResult) -> Plan:
    """The plan file of the tree path to the goal (or, unreached, to the best node)."""
    scenario, statics, task, space = setup.scenario, setup.statics, setup.task, setup.space
    path = result.path()
    l_mm = scenario.segment_length_mm
    end = path[-1]
    plan = Plan(
        **plan_header(setup.anatomy, statics, task, str(scenario.anatomy_path())),
        steps=[plan_step(n.segments, n.rotations_rad, n.result, l_mm) for n in path],
        result={"reached": result.reached, "tip_error_mm": round(end.distance_m / MM, 6),
                "explored": result.explored, "planning_s": round(result.planning_s, 3),
                "tree_nodes": len(result.nodes), "stop_reason": result.stop_reason,
                "tree_path_steps": len(result.path(result.goal or result.best)),
                "shortcut_solves": result.shortcut_solves,
                "best_tip_distance_mm": round(result.best.distance_m / MM, 6)},
        provenance=provenance(statics, scenario.planner.mode, scenario.planner.seed,
                              scenario.path),
        extra={"max_penetration_mm": round(max(n.penetration_m for n in path) / MM, 6),
               "penetration_limit_mm": MAX_PENETRATION_M / MM,
               "planner": planner_record(scenario, setup.tools, space),
               "forces": plan_forces(statics, [n.result for n in path],
                                     scenario.planner.friction_coefficient,
                                     limits_record(build_force_limits(scenario, statics, space),
                                                   statics.tools))})
    robot = scenario.robot_spec()
    if robot is not None:
        plan.extra["robot"] = robot.record()
        record_stages(plan, robot)
    if task.branch_goal is not None:
        plan.result["tip_branch"] = tip_branch_record(task, end.tip_W)
    if not result.reached:
        miss = best_tip_miss(task, result.best.tip_W)
        if miss is not None:
            plan.extra["miss"] = miss
    return plan


def planner_record(scenario, tools, space: SearchSpace) -> dict:
    return {"step_segments": space.step_segments,
            "step_rotation_deg": round(math.degrees(space.step_rotation_rad), 6),
            "max_explored": scenario.planner.max_explored,
            "time_budget_s": scenario.planner.time_budget_s,
            "actuated_tools": [tools[j].name for j in space.actuated],
            "segments_max": list(space.segments_max)}


def plan_from_controls(anatomy, statics, task: Task, segments: Sequence[Sequence[int]],
                       rotations_rad: Sequence[Sequence[float]], *,
                       mode: str = "hand-made control sequence",
                       scenario_path: Optional[str] = None,
                       tip_decimals: Optional[int] = 6) -> Plan:
    """A plan of a given control sequence (V(0) cold, then each step moved to from the
    previous shape, as the diagram and the robot replay it), with the tips the statics
    gives: for replaying a chosen manoeuvre or studying a sequence the planner did not make.
    Tips are written to `tip_decimals` mm decimals (None: full precision). Raises
    PlanningError at the first step with no equilibrium."""
    results = replay_steps(statics, segments, rotations_rad)
    if len(results) < len(segments) or not results[-1].success:
        k = len(results) - 1
        raise PlanningError(f"step {k} of the control sequence (segments {list(segments[k])}, "
                            f"rotations {[round(math.degrees(t), 6) for t in rotations_rad[k]]}"
                            f" deg) has no equilibrium from step {k - 1}: {results[-1].status};"
                            f" choose a smaller move.")
    l_mm = statics.l / MM
    error = task.tip_distance_m(results[-1].p_tip_W)
    return Plan(**plan_header(anatomy, statics, task),
                steps=[plan_step(m, t, r, l_mm, tip_decimals)
                       for m, t, r in zip(segments, rotations_rad, results)],
                result={"reached": task.reached(results[-1].p_tip_W, error),
                        "tip_error_mm": round(error / MM, 6),
                        "explored": len(segments), "planning_s": 0.0},
                provenance=provenance(statics, mode, scenario_path=scenario_path))


def tip_branch_record(task: Task, p_tip_W: np.ndarray) -> dict:
    """Which branch the tip is in, how deep (branch form)."""
    name, depth = task.tip_branch(p_tip_W)
    return {"branch": name, "depth_mm": round(depth / MM, 3)}


def best_tip_miss(task: Task, p_tip_W: np.ndarray) -> Optional[dict]:
    """How a tip that did not reach missed the goal ball, by the exact distance d to the
    wall. Every point within ε of the target q is between d(q) - ε and d(q) + ε from the wall
    (d is 1-Lipschitz). A tip near q (within d(q) + ε: the ball of radius d(q) about q is
    lumen) whose d is outside that band is beside the target: inserting further or less does
    not bring it in. None when the task has no exact distance (analytic lumens)."""
    if task.branch_goal is not None:
        return {"tip_branch": tip_branch_record(task, p_tip_W),
                "goal_distance_mm": round(task.tip_distance_m(p_tip_W) / MM, 6)}
    if task.exact_signed_distance is None:
        return None
    eps, q = task.tolerance_m, task.p_W_target
    d_tip, d_target = (float(task.exact_signed_distance(p)[0]) for p in (p_tip_W, q))
    low, high = max(d_target - eps, 0.0), d_target + eps
    near = float(np.linalg.norm(p_tip_W - q)) <= d_target + eps
    return {"tip_wall_distance_mm": round(d_tip / MM, 6),
            "goal_wall_distance_mm": [round(low / MM, 6), round(high / MM, 6)],
            "beside_target": bool(near and not low <= d_tip <= high)}


def scripted_plan(anatomy, statics, configurations) -> Plan:
    """A plan of hand-written configurations [(segments per tool, rotations per tool in
    degrees), ...], V(0) first, with no search: for replaying a chosen manoeuvre, and as a
    small plan for tests and examples, so its tips keep full precision."""
    return plan_from_controls(anatomy, statics, Task.from_anatomy(anatomy),
                              [list(m) for m, _ in configurations],
                              [[math.radians(t) for t in r] for _, r in configurations],
                              mode="scripted", tip_decimals=None)
