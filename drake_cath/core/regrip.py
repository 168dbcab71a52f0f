"""Where each insertion stage stands at each plan step, and the re-grips that keep it within
its travel (core.robot.Regrip): the plan file records both (`steps[].stage_mm`,
`steps[].regrip`), and the executor sends them as recorded.

A stage starts at its `position_at_start` with V(0) inserted and follows its tool's insertion.
When a step would carry it beyond its travel, the step is preceded by a re-grip: the clamp at
the introducer holds the tool while the stage runs back to its proximal end (0 mm; to the
distal end, its travel, before a withdrawal past 0), then the gripper takes the tool again.
Re-grips happen only where needed, so a plan within the travel has none and its stages are
where they always were: position_at_start + insertion - V(0).
"""

from typing import Optional, Sequence

from drake_cath.core.robot import Robot

STAGE_DECIMALS = 9
TRAVEL_SLACK_MM = 1e-9


def stage_schedule(robot: Robot, tool_names: Sequence[str],
                   insertion_mm: Sequence[Sequence[float]]
                   ) -> tuple[list[list[Optional[float]]], list[list[dict]]]:
    """(stage_mm per step and tool, None where no insertion axis drives the tool; the re-grips
    before each step's move, `{tool, stage_from_mm, stage_to_mm}`). A step that leaves the
    travel on an axis without a clutch keeps its stage there: the executor refuses it."""
    axes = [robot.insertion_axis(name) for name in tool_names]
    stages = [[None if found is None else float(found[1].position_at_start) for found in axes]]
    regrips: list[list[dict]] = [[]]
    for k in range(1, len(insertion_mm)):
        here, events = [], []
        for j, found in enumerate(axes):
            if found is None:
                here.append(None)
                continue
            axis = found[1]
            delta = insertion_mm[k][j] - insertion_mm[k - 1][j]
            stage = stages[-1][j] + delta
            outside = stage > axis.travel + TRAVEL_SLACK_MM or stage < -TRAVEL_SLACK_MM
            if outside and axis.regrip is not None:
                back = 0.0 if delta > 0 else float(axis.travel)
                events.append({"tool": tool_names[j],
                               "stage_from_mm": round(stages[-1][j], STAGE_DECIMALS),
                               "stage_to_mm": back})
                stage = back + delta
            here.append(round(stage, STAGE_DECIMALS))
        stages.append(here)
        regrips.append(events)
    return stages, regrips


def derived_stages(robot: Robot, tool_names: Sequence[str],
                   insertion_mm: Sequence[Sequence[float]]) -> list[list[Optional[float]]]:
    """The stages of a plan that records none (older plans): no re-grips."""
    axes = [robot.insertion_axis(name) for name in tool_names]
    return [[None if found is None else
             round(found[1].position_at_start + row[j] - insertion_mm[0][j], STAGE_DECIMALS)
             for j, found in enumerate(axes)] for row in insertion_mm]


def record_stages(plan, robot: Robot):
    """Writes the schedule into the plan's steps (`stage_mm`, and `regrip` where there is
    one), so the plan a user reviews holds every motion the robot will make."""
    stages, regrips = stage_schedule(robot, plan.tool_names,
                                     [s.insertion_mm for s in plan.steps])
    for step, stage, events in zip(plan.steps, stages, regrips):
        step.stage_mm, step.regrip = stage, (events or None)


def count_regrips(plan) -> int:
    return sum(len(s.regrip or ()) for s in plan.steps)
