"""Re-grips (core.robot.Regrip, core.regrip): the robots' clutch sections, the stage schedule a
plan records, the planner's reach, the G-code, its execution on a simulated GRBL board over a
pty, the simulator's accessory outputs, and the host's refusals before any motion."""

import json
import shutil

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_cath.actuation.gcode import PREAMBLE, POSTAMBLE, SYNC, build_program
from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.grbl_codes import GrblError, PlanRefused
from drake_cath.actuation.grbl_settings import read_settings_file
from drake_cath.actuation.run_log import read_log
from drake_cath.actuation.session import open_session
from drake_cath.actuation.simulator import SimulatedGrblController
from drake_cath.actuation.stepper_driver import StepperDriver
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan, two_tool_plan
from drake_cath.cli import main
from drake_cath.core.errors import ConfigError
from drake_cath.core.paths import ANATOMY_DIR, HARDWARE_DIR, SCENARIOS_DIR
from drake_cath.core.plan_file import read_plan
from drake_cath.core.regrip import record_stages, stage_schedule
from drake_cath.core.robot import load_robot
from drake_cath.planning.scenario import load_scenario
from drake_cath.planning.targets import target_scenario

PAPER = HARDWARE_DIR / "paper_guidewire_robot.yaml"
# Wire segments and degrees: 7.5 mm a step, three advances past a 10 mm travel, then a
# withdrawal below its 0 mm.
SEQUENCE = [(10, 0.0), (16, 0.0), (22, 20.0), (28, 20.0), (22, 10.0), (16, 10.0)]
REGRIP_BLOCK = ("M8", "G4 P0.25", "M3 S1000", "G4 P0.25", None, SYNC, "M5", "G4 P0.25", "M9",
                "G4 P0.25")


def robot_variant(tmp_path, name="short_robot.yaml", **replace):
    """The paper's robot with text replaced (default: a 10 mm stage that re-grips to 200 mm)."""
    replace = replace or {"travel: 100.0": "travel: 10.0",
                          "max_insertion_mm: 2450": "max_insertion_mm: 200"}
    text = PAPER.read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new, 1)
    shutil.copy(HARDWARE_DIR / "paper_guidewire_robot.grbl.txt", tmp_path)
    (tmp_path / name).write_text(text)
    return tmp_path / name


def regrip_plan(robot):
    plan = synthetic_guidewire_plan(SEQUENCE)
    record_stages(plan, robot)
    return plan


def test_shipped_robots_regrip_through_grbl_accessory_outputs():
    four = load_robot(HARDWARE_DIR / "four_axis_robot.yaml")
    for tool in four.tools():
        r = four.regrip(tool)
        assert (r.clamp_on, r.clamp_off, r.gripper_open, r.gripper_close) == \
            ("M8", "M9", "M3 S1000", "M5")
        assert r.max_insertion_mm > four.insertion_axis(tool)[1].travel
    two = load_robot(HARDWARE_DIR / "two_tool_robot.yaml")
    assert all(two.regrip(t) is None for t in two.tools())


@pytest.mark.parametrize("old, new, message", [
    ("clamp_on: M8", "clamp_on: M7", "ENABLE_M7"),
    ('gripper_open: "M3 S1000"', "gripper_open: M8", "one output of their own"),
    ("gripper_close: M5", "gripper_close: G4", "not a GRBL 1.1 accessory line"),
    ("max_insertion_mm: 2450", "max_insertion_mm: 80", "not beyond the stage travel"),
])
def test_bad_regrip_sections_are_refused(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_robot(robot_variant(tmp_path, **{old: new}))


def test_stages_follow_the_insertion_and_regrip_only_at_the_travel_ends(tmp_path):
    short = load_robot(robot_variant(tmp_path))
    insertions = [[m * 1.25, 12.5] for m, _ in SEQUENCE]
    stages, regrips = stage_schedule(short, ["radifocus_glidewire_035", "glidecath_5f"],
                                     insertions)
    assert [s[0] for s in stages] == [0.0, 7.5, 7.5, 7.5, 0.0, 2.5]
    assert all(s[1] is None for s in stages)  # the robot does not drive the catheter
    wire = "radifocus_glidewire_035"
    assert regrips == [[], [], [{"tool": wire, "stage_from_mm": 7.5, "stage_to_mm": 0.0}],
                       [{"tool": wire, "stage_from_mm": 7.5, "stage_to_mm": 0.0}], [],
                       [{"tool": wire, "stage_from_mm": 0.0, "stage_to_mm": 10.0}]]
    stages, regrips = stage_schedule(load_robot(PAPER), [wire, "glidecath_5f"], insertions)
    assert [s[0] for s in stages] == [i - 12.5 for i, _ in insertions] and not any(regrips)


def test_search_space_reaches_the_tools_insertion_limit():
    scenario = target_scenario(ANATOMY_DIR / "arch_type1.yaml", "RCCA")
    # 2300 mm wire and 850 mm catheter limits (four_axis_robot.yaml), 1.25 mm segments.
    assert scenario.max_segments(scenario.tool_specs()) == [1840, 680]
    default = load_scenario(SCENARIOS_DIR / "lcca_default.yaml")
    assert default.max_segments(default.tool_specs()) == [90, 90]  # one 100 mm stroke
    default.travel_mm = []
    assert default.max_segments(default.tool_specs()) == [1840, 680]


def test_plans_without_regrips_give_the_same_program():
    four = load_robot(HARDWARE_DIR / "four_axis_robot.yaml")
    plain = two_tool_plan()
    staged = two_tool_plan()
    record_stages(staged, four)
    assert all(s.regrip is None for s in staged.steps)
    lines = [[b.lines for b in m.boards] for m in build_program(plain, four).moves]
    assert lines == [[b.lines for b in m.boards] for m in build_program(staged, four).moves]
    assert "stage_mm" not in plain.to_dict()["steps"][0]


def test_regrip_plan_runs_on_the_simulator_as_recorded(tmp_path):
    robot_path = robot_variant(tmp_path)
    robot = load_robot(robot_path)
    plan_path = regrip_plan(robot).write(tmp_path / "plan.json")
    plan = read_plan(plan_path)
    assert [len(s.regrip or ()) for s in plan.steps] == [0, 0, 1, 1, 0, 1]
    log = tmp_path / "run.jsonl"
    assert main(["execute", str(plan_path), "--simulator", "--yes", "--allow-unreached",
                 "--robot", str(robot_path), "--log", str(log),
                 "--simulator-time-scale", "0.02"]) == 0
    records = [json.loads(line) for line in log.read_text().splitlines()]
    sent = [r for r in records if r["kind"] == "tx" and not r["text"].startswith("$")]
    program = build_program(plan, robot)
    expected = [*PREAMBLE, program.zero_line(robot.controllers[0])] + \
        [line for m in program.moves for line in m.board("wire").lines] + list(POSTAMBLE)
    assert [r["text"] for r in sent] == expected
    # Read against the plan itself: each re-grip's block, then the step ends at its stage.
    for k, step in enumerate(plan.steps[1:], start=1):
        lines = [r["text"] for r in sent if r["step"] == k]
        blocks = len(step.regrip or ())
        assert lines.count("M8") == blocks
        if blocks:
            assert tuple(None if line.startswith("G1") else line
                         for line in lines[:len(REGRIP_BLOCK)]) == REGRIP_BLOCK
            assert lines[4].startswith(f"G1 X{step.regrip[0]['stage_to_mm']:g} ")
        last_motion = [line for line in lines if line.startswith("G1")][-1]
        assert last_motion.startswith(f"G1 X{step.stage_mm[0]:g} ")
    complete = next(r for r in records if r["kind"] == "complete")
    assert complete["wpos"]["wire"][0] == pytest.approx(plan.steps[-1].stage_mm[0], abs=1e-3)


def test_simulator_switches_the_outputs_as_grbl_1_1h():
    settings = read_settings_file(HARDWARE_DIR / "paper_guidewire_robot.grbl.txt")
    with SimulatedGrblController(settings, time_scale=0.05) as sim:
        with GrblClient(sim.port, banner_timeout_s=0.2) as c:
            assert c.status().accessories in (None, "")
            for line, letters in (("M8", "F"), ("M3 S1000", "SF"), ("M3 S0", "F"),
                                  ("M4 S500", "CF"), ("M5", "F"), ("M9", "")):
                c.send(line)
                assert c.status().accessories == letters, line  # reported at once
            for line, code in (("M7", 20), ("M3 M5", 21)):
                with pytest.raises(GrblError) as e:
                    c.send(line)
                assert e.value.code == code
            c.send("M8")
            c.send("M3 S1000")
            c.soft_reset()  # mc_reset: spindle and coolant off
            status = c.status()
            while status.accessories is None:
                status = c.status()
            assert status.accessories == ""


def test_host_refuses_a_stage_move_beyond_the_travel(tmp_path):
    robot = load_robot(robot_variant(tmp_path))
    plan = regrip_plan(robot)
    plan.steps[2].regrip[0]["stage_to_mm"] = 12.0  # a recorded re-grip past the 10 mm
    plan.steps[2].stage_mm[0] = 19.5
    plan.steps[3].regrip[0]["stage_from_mm"] = 19.5
    with pytest.raises(PlanRefused, match=r"re-grip .* carriage at 12.000 mm, outside its "
                                          r"0..10 mm travel"):
        build_program(plan, robot)
    with pytest.raises(PlanRefused, match=r"plan step 2 puts .* at 11.250 mm .*outside its "
                                          r"0..10 mm"):
        build_program(synthetic_guidewire_plan(SEQUENCE), robot)  # no re-grips recorded
    clutchless = load_robot(robot_variant(tmp_path))
    clutchless.controllers[0].axes[0].regrip = None
    with pytest.raises(PlanRefused, match="has no regrip section"):
        build_program(regrip_plan(robot), clutchless)
    plan = regrip_plan(robot)
    plan.steps[3].stage_mm[0] = 9.0
    with pytest.raises(PlanRefused, match="inconsistent"):
        build_program(plan, robot)


def test_a_new_plan_in_the_driver_records_its_regrips_as_the_plan_file_does(tmp_path):
    """A replanned sequence (drake-cath run --execute) is a plan with the re-grips the plan
    builder would record: the same stages and re-grips as the recorded plan's."""
    robot = load_robot(robot_variant(tmp_path))
    plan = regrip_plan(robot)
    driver = StepperDriver(plan, robot, period_s=0.5)
    again = driver.plan_of(plan.configurations_m_rad())
    assert [s.stage_mm for s in again.steps] == [s.stage_mm for s in plan.steps]
    assert [s.regrip for s in again.steps] == [s.regrip for s in plan.steps]
    assert sum(bool(s.regrip) for s in again.steps) == 3


def test_stepper_driver_runs_the_regrips_and_measures_the_insertion(tmp_path):
    robot = load_robot(robot_variant(tmp_path))
    plan = regrip_plan(robot)
    q = plan.configurations_m_rad()
    builder = DiagramBuilder()
    times = np.arange(len(q) + 1, dtype=float)
    configuration = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        times, np.vstack([q, q[-1:]]).T)))
    step = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        times, np.append(np.arange(len(q)), len(q) - 1)[None, :].astype(float))))
    log = tmp_path / "driver.jsonl"
    with open_session(robot, log, simulator_time_scale=0.02, source="test") as session:
        driver = builder.AddSystem(StepperDriver(plan, robot, period_s=0.5))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(len(q) - 0.25)
        context = driver.GetMyContextFromRoot(simulator.get_context())
        measured = driver.GetOutputPort("measured_configuration_m_rad").Eval(context)
        # The stage stands at 2.5 mm after three re-grips; the wire is 20 mm in, as planned.
        assert session.simulators["wire"].work_position()[0] == pytest.approx(2.5)
        assert measured[0] == pytest.approx(q[-1, 0], abs=1e-12)
    sent = [r["text"] for r in read_log(log) if r["kind"] == "tx"]
    assert sent.count("M8") == sent.count("M9") == 3 and sent.count("M3 S1000") == 3
