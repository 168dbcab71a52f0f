"""`drake-cath forces PLAN`: a plan replayed step by step with the push and torque each move
needs at each wall friction coefficient μ, against the robot's limits and the Euler load of the
free length: where the replay ends (reached, an avoid region entered, or stalled at the first
move the robot cannot make). By default friction sets the forces, not the shapes (the replay
uses the frictionless statics, so its shapes are the plan's); with `--friction-solve` each
replay at μ > 0 moves the tools with friction in the shapes (statics/friction.py), so the
tools may end elsewhere, and a move whose friction solve does not settle ends the replay
("failed"). The forces at a friction solve's shape: the frictionless push ∂E*/∂L probed from
that shape plus the capstan-type friction bound of its own wall forces (statics/forces.py).
"""

import argparse
import dataclasses
import json
from typing import Sequence

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.plan_file import read_plan
from drake_cath.core.units import MM
from drake_cath.planning.force_limits import ForceLimits, build_force_limits, moved_dofs
from drake_cath.planning.friction_settings import FrictionSettings
from drake_cath.core.tools import check_friction_coefficient
from drake_cath.planning.planner import replay_steps
from drake_cath.planning.scenario import build_statics, load_scenario
from drake_cath.planning.setup import make_setup
from drake_cath.statics.forces import equilibrium_forces, insertion_push

DEFAULT_MUS = (0.0, 0.02, 0.05, 0.1)


def friction_replay(setup, plan, mus: Sequence[float], friction_solve: bool = False) -> dict:
    statics, task = setup.statics, setup.task
    n = len(statics.tools)
    mus = [check_friction_coefficient(m, "--mu") for m in mus]
    frictionless = replay_steps(statics, *plan.controls())
    if len(frictionless) < len(plan.steps) or not frictionless[-1].success:
        raise DrakeCathError(f"the plan does not replay: step {len(frictionless) - 1} has no "
                             f"equilibrium ({frictionless[-1].status}); was it made for this "
                             "scenario's anatomy and tools?")
    limits = build_force_limits(setup.scenario, statics, setup.space)
    if limits is None:  # the robot gives no limits: the buckling check alone
        limits = ForceLimits(statics, {}, {}, [0.0] * n)
    rows = []
    for mu in mus:
        results = frictionless
        if friction_solve and mu > 0:
            results = replay_steps(rough_statics(setup, mu), *plan.controls())
        rows.append(_replay_row(statics, task, limits, mu, results, frictionless))
    return {"plan_reached": bool(plan.result.get("reached")), "steps": len(plan.steps),
            "friction_solve": bool(friction_solve),
            "limits": {"thrust_N": {statics.tools[j].name: v for j, v in
                                    limits.thrust_N.items()},
                       "torque_Nm": {statics.tools[j].name: v for j, v in
                                     limits.torque_Nm.items()}},
            "tip_mm": [round(float(x) / MM, 3) for x in frictionless[-1].p_tip_W],
            "replays": rows}


def rough_statics(setup, mu: float):
    """The scenario's statics with wall friction μ on every tool, in the shapes."""
    return build_statics(dataclasses.replace(setup.scenario, friction=FrictionSettings(mu=mu)),
                         setup.anatomy, setup.tools)


def _replay_row(statics, task, limits: ForceLimits, mu: float, results, plan_shapes) -> dict:
    """Where the replay `results` (V(0) first) ends at wall friction μ, its peak push, and
    how far its shapes are from the plan's (`plan_shapes`, the frictionless replay)."""
    n = len(statics.tools)
    ends, stalled_at, why, peak = "reached", None, "", 0.0
    last = len(results) - 1
    if not results[-1].success:  # a friction solve that did not settle, or no equilibrium
        ends, stalled_at, why = "failed", last, results[-1].status
        results = results[:-1]
    for k in range(1, len(results)):
        parent, result = results[k - 1], results[k]
        inserted, _ = moved_dofs(parent, result)
        pushes = [insertion_push(statics, result, j) if j in inserted
                  else (float("nan"), "not moved") for j in range(n)]
        forces = equilibrium_forces(statics, result, [mu] * n, pushes=pushes)
        peak = max([peak] + [forces.tools[j].push_friction_N for j in inserted])
        reason = limits.verdict(parent, result, forces)
        if reason:
            ends, stalled_at, why = "stalled", k, reason
            break
    entered = next(((k, region) for k, r in enumerate(results)
                    if (region := task.entered_avoid(r.p_W[: max(r.segments) + 1]))), None)
    if ends == "reached":
        if entered is not None:
            ends, why = "avoid entered", f"step {entered[0]}: {entered[1]}"
        elif not task.reached(results[-1].p_tip_W):
            ends = "unreached"
    row = {"mu": mu, "ends": ends, "stalled_at_step": stalled_at, "why": why,
           "peak_push_N": round(peak, 6)}
    tip = results[-1].p_tip_W
    row["tip_from_plan_mm"] = round(float(np.linalg.norm(
        tip - plan_shapes[len(results) - 1].p_tip_W)) / MM, 3)
    row["max_node_from_plan_mm"] = round(max(float(np.max(np.linalg.norm(
        r.p_W - p.p_W, axis=1))) for r, p in zip(results, plan_shapes)) / MM, 3)
    if task.branch_goal is not None:
        branch, depth = task.tip_branch(tip)
        row["tip_branch"] = {"branch": branch, "depth_mm": round(depth / MM, 2)}
    return row


def register(subparsers):
    p = subparsers.add_parser("forces", help="replay a plan with the push and torque each "
                                             "move needs at several friction coefficients")
    p.add_argument("plan", help="plan.json")
    p.add_argument("--scenario", help="the scenario (default: the one the plan records)")
    p.add_argument("--mu", type=float, nargs="+", default=list(DEFAULT_MUS),
                   help="wall friction coefficients (default 0 0.02 0.05 0.1)")
    p.add_argument("--friction-solve", action="store_true",
                   help="replay each μ > 0 with friction in the shapes (the tools may end "
                        "elsewhere), not only in the forces")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    plan = read_plan(args.plan)
    scenario_path = args.scenario or plan.provenance.get("scenario")
    if not scenario_path:
        raise DrakeCathError(f"{args.plan} records no scenario; give --scenario S.yaml.")
    report = friction_replay(make_setup(load_scenario(scenario_path)), plan, args.mu,
                             args.friction_solve)
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"plan {args.plan}: {report['steps']} steps, planned "
          f"{'reached' if report['plan_reached'] else 'unreached'}; friction in the "
          f"{'shapes and forces' if report['friction_solve'] else 'forces only'}")
    for row in report["replays"]:
        where = f" at step {row['stalled_at_step']}" if row["stalled_at_step"] else ""
        branch = row.get("tip_branch")
        tip = f"tip {branch['branch']} {branch['depth_mm']:g} mm, " if branch else "tip "
        print(f"  mu {row['mu']:<5g} {row['ends']}{where}  peak push "
              f"{row['peak_push_N']:.3g} N  {tip}{row['tip_from_plan_mm']:g} mm from the "
              f"plan's (shapes within {row['max_node_from_plan_mm']:g} mm)  {row['why']}")
    return 0
