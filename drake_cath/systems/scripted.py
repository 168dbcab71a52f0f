"""A plan from a hand-written sequence of configurations (no search): each step is solved by
the statics warm-started from the previous one, exactly as the diagram replays it. Useful to
replay a chosen manoeuvre, and as a small plan for tests and examples.
"""

import math
import time
from typing import Sequence

import numpy as np

from drake_cath import __version__
from drake_cath.core.errors import PlanningError
from drake_cath.core.plan_file import Plan, PlanStep
from drake_cath.core.units import MM
from drake_cath.statics.telescoping import TelescopingStatics


def _pose_mm(X) -> list:
    """A 4x4 pose with its translation in mm, as the plan file stores it."""
    matrix = X.GetAsMatrix4()
    matrix[:3, 3] /= MM
    return matrix.tolist()


def plan_header(anatomy, statics: TelescopingStatics) -> dict:
    """The plan fields that describe the set-up: tools, anatomy, start and goal (mm, deg)."""
    return dict(
        segment_length_mm=statics.l / MM,
        tools=[{"name": tool.name} for tool in statics.tools],
        anatomy={"name": anatomy.spec.name, "mesh": str(anatomy.spec.mesh_path()),
                 "sha256": anatomy.sha256, "X_WA": _pose_mm(anatomy.X_WAp)},
        start={"point_mm": (statics.p_WB / MM).tolist(),
               "direction": statics.R_WB[:, 2].tolist(),
               "bend_reference": statics.R_WB[:, 0].tolist()},
        goal={"target_mm": (anatomy.p_W_target / MM).tolist(),
              "tolerance_mm": anatomy.target_tolerance_m / MM,
              "avoid": [{"name": a.name, "center_mm": (a.center_W / MM).tolist(),
                         "radius_mm": a.radius_m / MM} for a in anatomy.avoid]})


def scripted_plan(anatomy, statics: TelescopingStatics,
                  configurations: Sequence[tuple[Sequence[int], Sequence[float]]]) -> Plan:
    """configurations: [(segments per tool, rotations per tool in degrees), ...], V(0) first."""
    start = time.perf_counter()
    steps, previous = [], None
    for k, (segments, rotations_deg) in enumerate(configurations):
        result = statics.move(previous, list(segments), [math.radians(t) for t in rotations_deg])
        if not result.success:
            raise PlanningError(f"scripted step {k} (segments {list(segments)}, rotations "
                                f"{list(rotations_deg)} deg) has no equilibrium from step "
                                f"{k - 1}: {result.status}; choose a smaller move.")
        steps.append(PlanStep(
            segments=[int(m) for m in segments],
            insertion_mm=[m * statics.l / MM for m in segments],
            rotation_deg=[float(t) for t in rotations_deg],
            tip_mm=(result.p_tip_W / MM).tolist(), energy_J=result.energy_J,
            contacts=int(len(result.contact_nodes))))
        previous = result
    tip_error_mm = float(np.linalg.norm(previous.p_tip_W - anatomy.p_W_target) / MM)
    return Plan(**plan_header(anatomy, statics), steps=steps,
                result={"reached": tip_error_mm <= anatomy.target_tolerance_m / MM,
                        "tip_error_mm": tip_error_mm, "explored": len(steps),
                        "planning_s": time.perf_counter() - start},
                provenance={"version": __version__, "seed": None, "solver": statics.solver_name,
                            "planner": "scripted"})
