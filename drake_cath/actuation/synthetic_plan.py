"""SYNTHETIC plans for exercising the robots and the simulator: well-formed drake_cath.plan/1
files whose tools insert and turn in a made-up sequence. No statics or anatomy stand
behind it (its tips are a straight line); never use it on a patient or a phantom as a route.
"""

import numpy as np

from drake_cath.core.plan_file import Plan, PlanStep

SEGMENT_LENGTH_MM = 1.25
# (guidewire segments, guidewire rotation deg) per step; step 0 is V(0), the paper's start
# with both tools 12.5 mm in. Includes a retraction and turns both ways.
GUIDEWIRE_SEQUENCE = ((10, 0.0), (12, 0.0), (14, 0.0), (16, 30.0), (18, 60.0), (17, 60.0),
                      (19, 45.0), (21, -15.0), (23, -15.0), (25, 20.0), (27, 20.0), (29, 20.0))


def synthetic_guidewire_plan(sequence=GUIDEWIRE_SEQUENCE, catheter_segments: int = 10,
                             segment_length_mm: float = SEGMENT_LENGTH_MM) -> Plan:
    """Guidewire (tool 1) moves as `sequence`; the catheter (tool 2) stays at V(0)."""
    p_start = np.array([0.0, 0.0, 0.0])
    direction = np.array([0.0, 0.0, 1.0])
    steps = []
    for segments, rotation in sequence:
        tip = p_start + direction * segments * segment_length_mm
        steps.append(PlanStep(segments=[segments, catheter_segments],
                              insertion_mm=[segments * segment_length_mm,
                                            catheter_segments * segment_length_mm],
                              rotation_deg=[rotation, 0.0], tip_mm=tip.tolist()))
    return Plan(
        segment_length_mm=segment_length_mm,
        tools=[{"name": "radifocus_glidewire_035", "kind": "guidewire"},
               {"name": "glidecath_5f", "kind": "catheter"}],
        anatomy={"mesh": "none (synthetic)", "sha256": "", "X_WA": np.eye(4).tolist()},
        start={"point_mm": p_start.tolist(), "direction": direction.tolist(),
               "bend_reference": [1.0, 0.0, 0.0]},
        goal={"target_mm": steps[-1].tip_mm, "tolerance_mm": 2.0, "avoid": []},
        steps=steps,
        result={"reached": False, "tip_error_mm": None, "explored": 0, "planning_s": 0.0},
        provenance={"version": "synthetic", "seed": 0, "solver": "none",
                    "note": "SYNTHETIC actuation test plan: no statics, no anatomy"})


# (wire segments, wire deg, catheter segments, catheter deg) per step, for robots that drive
# both tools: steps that move several degrees of freedom at once, over several sub-steps.
TWO_TOOL_SEQUENCE = ((10, 0.0, 10, 0.0), (12, 0.0, 12, 0.0), (14, 20.0, 13, 0.0),
                     (15, 20.0, 15, -15.0), (17, 35.0, 15, -15.0), (16, 35.0, 17, 0.0),
                     (18, 50.0, 18, 10.0))


def two_tool_plan(sequence=TWO_TOOL_SEQUENCE,
                  segment_length_mm: float = SEGMENT_LENGTH_MM) -> Plan:
    """The guidewire (tool 1) and the vertebral catheter (tool 2) both move as `sequence`."""
    plan = synthetic_guidewire_plan([(m, r) for m, r, _, _ in sequence],
                                    segment_length_mm=segment_length_mm)
    plan.tools[1] = {"name": "vertebral_catheter_5f", "kind": "catheter"}
    for step, (_, _, m, r) in zip(plan.steps, sequence):
        step.segments[1], step.insertion_mm[1], step.rotation_deg[1] = \
            m, m * segment_length_mm, r
    return plan
