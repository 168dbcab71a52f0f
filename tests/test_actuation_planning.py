"""The planner plans for a robot: a scenario names it (`robot:`), `--robot` overrides it, the
planner moves only its degrees of freedom (the others stay at V(0)), and the plan records it."""

import dataclasses
from pathlib import Path

import pytest

from drake_cath.core.errors import ConfigError
from drake_cath.planning.scenario import load_scenario, with_overrides
from drake_cath.planning.setup import make_setup
from drake_cath.planning.run import plan_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "models" / "scenarios"


@pytest.mark.parametrize("path", [SCENARIOS / f"{name}.yaml" for name in
                                  ("lcca_default", "lcca_type2", "lcca_type3", "lcca_bovine")]
                         + [REPO / "tests" / "data" / "lcca_steve.yaml"], ids=lambda p: p.stem)
def test_lcca_scenarios_name_the_four_axis_robot(path):
    scenario = load_scenario(path)
    robot = scenario.robot_spec()
    assert robot.name == "four_axis_robot"
    tools = scenario.tool_specs()
    assert scenario.actuated_indices(tools) == [0, 1]
    assert scenario.driven_indices(tools, "rotation") == [0, 1]


def test_robot_override_restricts_the_degrees_of_freedom():
    scenario = with_overrides(load_scenario(SCENARIOS / "lcca_default.yaml"),
                              robot=str(REPO / "hardware" / "two_tool_robot.yaml"))
    tools = scenario.tool_specs()
    assert scenario.driven_indices(tools, "insertion") == [0, 1]
    assert scenario.driven_indices(tools, "rotation") == [0]
    setup = make_setup(scenario)
    assert setup.space.inserted == [0, 1] and setup.space.rotated == [0]
    m0, t0 = setup.space.initial_segments, setup.space.initial_rotations_rad
    segments, rotations = setup.space.clamp([m0[0] + 2, m0[1] + 2], [0.3, 0.4])
    assert segments == (m0[0] + 2, m0[1] + 2) and rotations == (0.3, t0[1])


def test_a_robot_for_other_tools_is_refused():
    scenario = load_scenario(SCENARIOS / "lcca_default.yaml")
    scenario = dataclasses.replace(scenario, tools=["radifocus_glidewire_035", "glidecath_5f"],
                                   planner=dataclasses.replace(scenario.planner,
                                                               actuated_tools=[]))
    with pytest.raises(ConfigError, match="drives .*vertebral_catheter_5f.*not among"):
        with_overrides(scenario)


@pytest.mark.parametrize("robot, still", [("paper_guidewire_robot", {(1, "insertion"),
                                                                    (1, "rotation")}),
                                          ("two_tool_robot", {(1, "rotation")})])
@pytest.mark.parametrize("mode", ["guided", "paper"])
def test_the_planner_moves_only_the_robots_degrees_of_freedom(robot, still, mode):
    scenario = with_overrides(load_scenario(SCENARIOS / "lcca_default.yaml"), mode=mode,
                              max_explored=40, verify_with="none",
                              robot=str(REPO / "hardware" / f"{robot}.yaml"))
    outcome = plan_scenario(scenario)
    steps = outcome.plan.steps
    first = steps[0]
    for j, dof in still:
        values = [s.segments[j] if dof == "insertion" else s.rotation_deg[j] for s in steps]
        assert set(values) == {first.segments[j] if dof == "insertion"
                               else first.rotation_deg[j]}
    attempts = outcome.result.attempts
    assert all(a.segments[1] == first.segments[1] for a in attempts) or \
        (1, "insertion") not in still
    assert len(attempts) > 5
    record = outcome.plan.extra["robot"]
    assert record["name"] == robot
    assert [tuple(d) for d in record["dofs"]] == \
        [(t, d) for t, d in scenario.robot_spec().dofs()]
