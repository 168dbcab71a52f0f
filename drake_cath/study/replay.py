"""Open-loop execution of a plan in a perturbed anatomy (paper section IV-B).

The plan's control sequence (M_j, θ_j per step), computed on the nominal anatomy, is replayed
unchanged after the vessels moved by X_AAp(a, b, α); the tools' base stays at the nominal
introducer. A point with wall friction μ > 0 (the fourth axis) replays with friction in the
shapes (drake_cath.statics.friction), μ on both tools. Each step is a quasi-static solve warm-started from the previous step's shape
(V(0) cold), the same rule the planner's DIR_KIN used, so the unperturbed replay reproduces
the plan's own tips.

Outcome of one grid point:
- success: the final tip is within the target tolerance and no node of any tool ever entered
  an avoid region;
- "start outside lumen": the fixed introducer is not inside the moved vessel with the
  outermost tool's clearance (nothing is solved: the tools would start in the wall);
- "entered <region> at step k/N": the first step at which a node lay in an avoid sphere;
- "solver failed at step k/N: <status>": no equilibrium inside the moved lumen (or, at μ > 0,
  a friction solve that did not settle);
- "stalled": all steps ran but the tip ended outside the tolerance; the row gives where it
  ended, the step after which it stopped approaching the target and the nearest landmark.
"""

import dataclasses
import math
import time
from pathlib import Path
from typing import Optional

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.plan_file import Plan, read_plan
from drake_cath.core.units import MM
from drake_cath.planning import plan_builder
from drake_cath.planning.friction_settings import FrictionSettings
from drake_cath.planning.scenario import build_statics, load_scenario, with_overrides
from drake_cath.planning.setup import Setup, ThroughSetup, make_setup
from drake_cath.study.grid import CoronalFrame, GridPoint, PerturbationFrame

# The plan's start pose and the scenario's must agree to this (mm): else the plan was made
# for another introducer.
START_MATCH_MM = 1e-3


def check_plan_matches(plan: Plan, plan_path, anatomy, statics, scenario) -> None:
    """Refuses a plan made for another anatomy, introducer, tool set or segment length."""
    sha = plan.anatomy.get("sha256")
    if sha != anatomy.sha256:
        raise DrakeCathError(
            f"{plan_path} was planned on anatomy '{plan.anatomy.get('name', '?')}' (mesh sha256 "
            f"{str(sha)[:12]}...) but scenario {Path(scenario.path).name} uses "
            f"'{anatomy.spec.name}' (sha256 {anatomy.sha256[:12]}...); study a plan made for "
            f"this scenario's anatomy, or pass the scenario the plan was made with.")
    names = [t.name for t in statics.tools]
    if plan.tool_names != names:
        raise DrakeCathError(f"{plan_path} moves tools {plan.tool_names} but the scenario has "
                             f"{names}; use the scenario the plan was made with.")
    if abs(plan.segment_length_mm - statics.l / MM) > 1e-9:
        raise DrakeCathError(f"{plan_path} has {plan.segment_length_mm} mm segments, the "
                             f"scenario {statics.l / MM} mm; use the scenario the plan was "
                             f"made with.")
    start = np.asarray(plan.start.get("point_mm", []), float)
    if start.shape != (3,) or np.linalg.norm(start - statics.p_WB / MM) > START_MATCH_MM:
        raise DrakeCathError(f"{plan_path} starts at {start.tolist()} mm but the scenario's "
                             f"introducer is at {(statics.p_WB / MM).round(3).tolist()} mm; "
                             f"use the scenario the plan was made with.")


@dataclasses.dataclass
class ReplayWorld(ThroughSetup):
    """Everything a worker builds once: the scenario's world, the plan and the frame."""
    setup: Setup
    plan: Plan
    frame: CoronalFrame
    segments: list
    rotations_rad: list

    @classmethod
    def load(cls, scenario_path, plan_path, frame: Optional[PerturbationFrame] = None,
             solver: Optional[str] = None) -> "ReplayWorld":
        scenario = load_scenario(scenario_path)
        if solver is not None:
            scenario = with_overrides(scenario, solver=solver)
        plan = read_plan(plan_path)
        setup = make_setup(scenario)
        check_plan_matches(plan, plan_path, setup.anatomy, setup.statics, scenario)
        setup.anatomy.lumen  # build (or load) the smooth field once per worker
        coronal = CoronalFrame.from_spec(frame or PerturbationFrame(),
                                         setup.anatomy.landmarks_A())
        segments, rotations = plan.controls()
        return cls(setup, plan, coronal, segments, rotations)

    def landmarks_W(self, anatomy) -> dict:
        return {name: anatomy.X_WAp @ p for name, p in self.anatomy.landmarks_A().items()
                if not name.startswith("avoid:")}


def replay_point(world: ReplayWorld, point: GridPoint) -> dict:
    """Replays the plan open-loop at one grid point; returns the study row (mm, deg)."""
    start_time = time.perf_counter()
    moved = world.setup.moved(world.frame.X_AAp(point.a_mm, point.b_mm, point.alpha_deg))
    anatomy, statics, task = moved.anatomy, moved.statics, moved.task
    if point.mu > 0:  # the fourth axis: both tools' wall friction, in the shapes
        statics = build_statics(
            dataclasses.replace(world.scenario, friction=FrictionSettings(mu=point.mu)),
            anatomy, world.tools)
    row = {**point.as_dict(), "group": point.group, "success": False, "failure": "",
           "tip_error_mm": None, "steps_run": 0, "steps": len(world.segments),
           "tip_mm": None, "tips_mm": [], "max_penetration_mm": None, "solver": "",
           "seconds": 0.0}
    clearance = max(t.radius_m for t in world.tools)
    d_start = float(anatomy.exact_signed_distance(statics.p_WB[None])[0])
    if d_start < clearance:
        row["failure"] = (f"start outside lumen: the fixed introducer is {d_start / MM:.2f} mm "
                          f"from the moved wall (needs {clearance / MM:.2f} mm)")
        row["seconds"] = round(time.perf_counter() - start_time, 3)
        return row
    previous, tips, distances, penetration = None, [], [], 0.0
    entered_sphere = False  # the point criterion's avoid check, beside a branch goal
    n = len(world.segments)
    for k, (segments, rotations) in enumerate(zip(world.segments, world.rotations_rad)):
        result = statics.move(previous, segments, rotations)
        row["solver"] = result.solver
        if not result.success:
            row["failure"] = f"solver failed at step {k}/{n - 1}: {result.status}"
            break
        row["steps_run"] = k + 1
        tips.append(result.p_tip_W.copy())
        distances.append(task.tip_distance_m(result.p_tip_W))
        d = anatomy.exact_signed_distance(result.p_W[1:])
        radius = statics.problem(segments, rotations).node_radius[1:]
        penetration = max(penetration, float(np.max(radius - d)), 0.0)
        nodes = result.p_W[: max(segments) + 1]
        if task.branch_goal is not None:
            entered_sphere |= any(np.any(np.linalg.norm(nodes - a.center_W, axis=1) <
                                         a.radius_m) for a in anatomy.avoid)
        region = task.entered_avoid(nodes)
        if region is not None:
            row["failure"] = f"entered {region} at step {k}/{n - 1}"
            break
        previous = result
    row["tips_mm"] = [(t / MM).round(6).tolist() for t in tips]
    row["max_penetration_mm"] = round(penetration / MM, 6)
    if tips:
        row["tip_mm"] = row["tips_mm"][-1]
        row["tip_error_mm"] = round(distances[-1] / MM, 6)
    if task.branch_goal is not None and tips:
        # Beside the scenario's branch criterion: the tip's branch and depth, and the
        # paper's point criterion (within ε of the moved target point, no avoid sphere).
        name, depth = task.tip_branch(tips[-1])
        row["tip_branch"] = {"branch": name, "depth_mm": round(depth / MM, 3)}
        point_error = float(np.linalg.norm(tips[-1] - task.point_target_W))
        row["point_tip_error_mm"] = round(point_error / MM, 6)
        row["point_success"] = bool(row["steps_run"] == n and not row["failure"] and
                                    not entered_sphere and
                                    point_error < task.tolerance_m)
    if not row["failure"]:
        if task.reached(tips[-1], distances[-1]):
            row["success"] = True
        else:
            row["failure"] = _stall_text(world, anatomy, tips, distances, task.tolerance_m)
    row["seconds"] = round(time.perf_counter() - start_time, 3)
    return row


def _stall_text(world, anatomy, tips, distances, tolerance_m) -> str:
    best = int(np.argmin(distances))
    landmarks = world.landmarks_W(anatomy)
    near = min(landmarks, key=lambda name: np.linalg.norm(landmarks[name] - tips[-1]))
    where = ", ".join(f"{v:.1f}" for v in tips[-1] / MM)
    return (f"stalled: tip ended {distances[-1] / MM:.1f} mm from the target (tolerance "
            f"{tolerance_m / MM:.1f} mm) at ({where}) mm near {near.replace('branch:', '')}; "
            f"closest {distances[best] / MM:.1f} mm at step {best}/{len(distances) - 1}")


def plan_from_controls(scenario, segments, rotations_deg, out_path=None, anatomy=None) -> Plan:
    """A plan file for a hand-made control sequence (V(0) cold, then warm steps), with the
    tips the statics gives: for studying a sequence the planner did not produce."""
    setup = make_setup(scenario, anatomy)
    plan = plan_builder.plan_from_controls(
        setup.anatomy, setup.statics, setup.task, segments,
        [[math.radians(t) for t in r] for r in rotations_deg], scenario_path=scenario.path)
    if out_path is not None:
        plan.write(out_path)
    return plan
