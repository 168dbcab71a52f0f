"""The StepperDriver LeafSystem in a Drake diagram, driven like the PlanSource drives it, on
simulated boards (a GrblSession opened without ports): the paper's one-board robot, and the
four-axis robot of two boards, whose diagram run sends the lines `drake-cath execute` sends."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.grbl_settings import load_checked_robot
from drake_cath.actuation.run_log import RunLog, read_log
from drake_cath.actuation.session import GrblSession, open_session
from drake_cath.actuation.stepper_driver import StepperDriver
from drake_cath.actuation.synthetic_plan import (GUIDEWIRE_SEQUENCE, synthetic_guidewire_plan,
                                                two_tool_plan)
from drake_cath.cli import main
from drake_cath.core.paths import HARDWARE_DIR
from drake_cath.core.errors import ActuationError


@pytest.fixture(scope="module")
def mechanism():
    return load_checked_robot(HARDWARE_DIR / "paper_guidewire_robot.yaml")


def simulated_session(mechanism, log_path) -> GrblSession:
    return open_session(mechanism, log_path, simulator_time_scale=0.02, source="test")


def sent_lines(log_path) -> list[str]:
    return [r["text"] for r in read_log(log_path) if r["kind"] in ("tx", "rt")]


def zero_order_hold(values: np.ndarray, dt: float) -> TrajectorySource:
    times = dt * np.arange(len(values) + 1)
    samples = np.vstack([values, values[-1:]]).T
    return TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times, samples))


def test_driver_executes_every_plan_step(mechanism, tmp_path):
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    assert q.shape == (12, 4)
    assert q[5, 0] == pytest.approx(17 * 1.25e-3) and q[5, 1] == pytest.approx(math.pi / 3)
    builder = DiagramBuilder()
    configuration = builder.AddSystem(zero_order_hold(q, 1.0))
    step = builder.AddSystem(zero_order_hold(np.arange(len(q), dtype=float)[:, None], 1.0))
    with simulated_session(mechanism, tmp_path / "run.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism, period_s=0.5))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(len(q) - 0.25)
        context = driver.GetMyContextFromRoot(simulator.get_context())
        assert driver.GetOutputPort("step_done").Eval(context)[0] == len(q) - 1
        measured = driver.GetOutputPort("measured_configuration_m_rad").Eval(context)
        # The guidewire's insertion exactly; its rotation to the 0.75° microstep (20° -> 20.25°).
        assert measured[0] == pytest.approx(q[-1, 0], abs=1e-12)
        assert abs(measured[1] - q[-1, 1]) <= math.radians(0.375)
        last = driver._program.moves[-1]
        assert session.simulators['wire'].machine_steps()[:2] == last.boards[0].steps


def test_driver_refuses_a_configuration_that_is_not_the_plan(mechanism, tmp_path):
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    wrong = q[1].copy()
    wrong[0] += 0.5e-3  # half a millimetre beyond plan step 1
    builder = DiagramBuilder()
    configuration = builder.AddSystem(ConstantVectorSource(wrong))
    step = builder.AddSystem(ConstantVectorSource([1.0]))
    with simulated_session(mechanism, tmp_path / "run.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        sent_on_connecting = sent_lines(session.log.path)
        with pytest.raises(PlanRefused, match="only executes plan steps"):
            simulator.AdvanceTo(0.2)
        assert sent_lines(session.log.path) == sent_on_connecting  # refused: nothing was sent
        assert session.simulators['wire'].machine_steps() == (0, 0, 0)


def test_driver_refuses_a_plan_that_moves_the_catheter(mechanism, tmp_path):
    plan = synthetic_guidewire_plan()
    plan.steps[2].rotation_deg[1] = 45.0
    with pytest.raises(PlanRefused, match="which the robot paper_guidewire_robot does not drive"):
        StepperDriver(plan, mechanism)  # before any session exists


def test_hardware_driver_needs_the_operator_at_v0(mechanism, tmp_path):
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    builder = DiagramBuilder()
    configuration = builder.AddSystem(ConstantVectorSource(q[0]))
    step = builder.AddSystem(ConstantVectorSource([0.0]))
    # A session on the robot that was never connected: the driver must refuse before using it.
    session = GrblSession(mechanism, {"wire": GrblClient("/dev/ttyDOES_NOT_EXIST")},
                          RunLog(tmp_path / "run.jsonl"), simulators={})
    with session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        with pytest.raises(ActuationError,
                           match="operator_confirmed_at_v0=True; nothing was moved"):
            simulator.AdvanceTo(0.1)


def test_driver_behind_the_plan_source(mechanism, tmp_path):
    plan_source = pytest.importorskip("drake_cath.systems.plan_source")
    plan = synthetic_guidewire_plan()
    step_s = 0.5
    builder = DiagramBuilder()
    source = builder.AddSystem(plan_source.PlanSource(plan_source.plan_schedule(plan), step_s))
    with simulated_session(mechanism, tmp_path / "r.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism, period_s=step_s / 2))
        for name in ("configuration_m_rad", "plan_step"):
            builder.Connect(source.GetOutputPort(name), driver.GetInputPort(name))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(step_s * len(plan.steps))
        context = driver.GetMyContextFromRoot(simulator.get_context())
        assert driver.GetOutputPort("step_done").Eval(context)[0] == len(plan.steps) - 1
        last = driver._program.moves[-1]
        assert session.simulators['wire'].machine_steps()[:2] == last.boards[0].steps


def test_each_context_is_a_run_from_v0(mechanism, tmp_path):
    """The driver keeps its run in the Context: after the operator puts the robot back at V(0),
    a new Context replays the plan on the same diagram and session."""
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    builder = DiagramBuilder()
    configuration = builder.AddSystem(zero_order_hold(q, 1.0))
    step = builder.AddSystem(zero_order_hold(np.arange(len(q), dtype=float)[:, None], 1.0))
    with simulated_session(mechanism, tmp_path / "run.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism, period_s=0.5))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        diagram = builder.Build()
        last = driver._program.moves[-1]
        for _ in range(2):
            simulator = Simulator(diagram)
            driver.bind_session(simulator.get_mutable_context(), session)
            simulator.AdvanceTo(len(q) - 0.25)
            context = driver.GetMyContextFromRoot(simulator.get_context())
            assert driver.GetOutputPort("step_done").Eval(context)[0] == len(q) - 1
            assert session.simulators['wire'].machine_steps()[:2] == last.boards[0].steps
            session.simulators['wire'].hand_move_to(0.0, 0.0)  # back to V(0), where the run started
        assert [r["kind"] for r in read_log(session.log.path)].count("zero") == 2


def test_diagram_run_sends_what_execute_sends_on_two_boards(tmp_path):
    """The same plan through `drake-cath execute --simulator` and through a Simulator of
    StepperDriver on simulated boards: the same lines to the same boards, in the same order."""
    robot = load_checked_robot(HARDWARE_DIR / "four_axis_robot.yaml")
    plan = two_tool_plan()
    plan.result["reached"] = True
    path = plan.write(tmp_path / "plan.json")
    execute_log = tmp_path / "execute.jsonl"
    assert main(["execute", str(path), "--simulator", "--yes", "--robot", robot.path,
                 "--simulator-time-scale", "0.02", "--log", str(execute_log)]) == 0
    q = plan.configurations_m_rad()
    builder = DiagramBuilder()
    configuration = builder.AddSystem(zero_order_hold(q, 1.0))
    step = builder.AddSystem(zero_order_hold(np.arange(len(q), dtype=float)[:, None], 1.0))
    driver_log = tmp_path / "driver.jsonl"
    with open_session(robot, driver_log, simulator_time_scale=0.02) as session:
        driver = builder.AddSystem(StepperDriver(plan, robot, period_s=0.5))
        builder.Connect(configuration.get_output_port(),
                        driver.GetInputPort("configuration_m_rad"))
        builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(len(q) - 0.25)
        context = driver.GetMyContextFromRoot(simulator.get_context())
        assert driver.GetOutputPort("step_done").Eval(context)[0] == len(q) - 1
        final = driver._program.moves[-1]
        for board in final.boards:
            assert session.simulators[board.controller].machine_steps()[:2] == board.steps
        measured = driver.GetOutputPort("measured_configuration_m_rad").Eval(context)
        assert measured[[0, 2]] == pytest.approx(q[-1, [0, 2]], abs=1e-12)

    def lines(log):
        return [(r["board"], r["text"]) for r in read_log(log) if r["kind"] == "tx"]

    assert lines(driver_log) == lines(execute_log)
    assert len({board for board, _ in lines(execute_log)}) == 2


def test_the_driver_holds_no_session(mechanism, tmp_path):
    """The session lives in the Context the caller bound it to: not on the System, shared
    (not copied) by a cloned Context, and an unbound Context is refused before anything runs."""
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    builder = DiagramBuilder()
    configuration = builder.AddSystem(ConstantVectorSource(q[0]))
    step = builder.AddSystem(ConstantVectorSource([0.0]))
    driver = builder.AddSystem(StepperDriver(plan, mechanism))
    builder.Connect(configuration.get_output_port(), driver.GetInputPort("configuration_m_rad"))
    builder.Connect(step.get_output_port(), driver.GetInputPort("plan_step"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    with pytest.raises(ActuationError, match="no session bound to this Context"):
        simulator.AdvanceTo(0.1)
    with simulated_session(mechanism, tmp_path / "run.jsonl") as session:
        assert not any(isinstance(v, GrblSession) for v in vars(driver).values())
        context = diagram.CreateDefaultContext()
        driver.bind_session(context, session)
        clone = driver.GetMyContextFromRoot(context.Clone())
        assert driver._session(clone) is session
        assert not any(isinstance(v, GrblSession) for v in vars(driver).values())


# A replan at plan step 3 (from the wire at 16 segments and 30°): on to 22 segments, turning
# back to -20°.
REPLAN_FROM_STEP_3 = ((16, 30.0), (18, 0.0), (20, -20.0), (22, -20.0))


def test_a_replanned_sequence_reaches_the_boards_as_a_new_plan(mechanism, tmp_path):
    plan_source = pytest.importorskip("drake_cath.systems.plan_source")
    plan = synthetic_guidewire_plan()
    replanned = synthetic_guidewire_plan(REPLAN_FROM_STEP_3)
    step_s = 0.5

    def replanner(request):
        if request.step != 3:
            return None
        assert np.allclose(request.configuration_m_rad, replanned.configurations_m_rad()[0])
        return plan_source.Schedule(replanned.configurations_m_rad(), replanned.tips_m())

    builder = DiagramBuilder()
    source = builder.AddSystem(plan_source.PlanSource(plan_source.plan_schedule(plan), step_s,
                                                      replanner=replanner))
    far = builder.AddSystem(ConstantVectorSource([1.0, 1.0, 1.0]))  # always "off the plan"
    builder.Connect(far.get_output_port(), source.GetInputPort("tip_estimate_W_m"))
    with simulated_session(mechanism, tmp_path / "r.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism, period_s=step_s / 2))
        for name in ("configuration_m_rad", "plan_step", "planned_configurations_m_rad"):
            builder.Connect(source.GetOutputPort(name), driver.GetInputPort(name))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(step_s * 7.5)
        context = driver.GetMyContextFromRoot(simulator.get_context())
        assert driver.GetOutputPort("step_done").Eval(context)[0] == 6
        executed = synthetic_guidewire_plan(GUIDEWIRE_SEQUENCE[:4] + REPLAN_FROM_STEP_3[1:])
        program = build_program(executed, mechanism)
        assert session.simulators['wire'].machine_steps()[:2] == program.moves[-1].boards[0].steps
    records = read_log(tmp_path / "r.jsonl")
    sent = [r["text"] for r in records if r["kind"] == "tx"
            and (r["text"].startswith("G1 ") or r["text"] == "G4 P0")]
    assert sent == [line for m in program.moves for line in m.board("wire").lines]
    events = [r["text"] for r in records if r["kind"] == "event"]
    assert any(e.startswith("new plan after step 3: 6 steps") for e in events), events


class _SwitchingSource(LeafSystem):
    """Plays `first` until `switch_s`, then `second` (both whole sequences from V(0)): a
    source that rewrites a step already run, which no PlanSource does."""

    def __init__(self, first, second, switch_s, step_s):
        super().__init__()
        rows = lambda t: second if t >= switch_s else first  # noqa: E731
        k = lambda c: min(int(c.get_time() / step_s + 1e-9), len(first) - 1)  # noqa: E731
        self.DeclareVectorOutputPort(
            "configuration_m_rad", first.shape[1],
            lambda c, o: o.SetFromVector(rows(c.get_time())[k(c)]))
        self.DeclareVectorOutputPort("plan_step", 1, lambda c, o: o.SetFromVector([k(c)]))
        self.DeclareAbstractOutputPort("planned_configurations_m_rad",
                                       lambda: AbstractValue.Make(first),
                                       lambda c, o: o.set_value(rows(c.get_time())))


def test_a_new_plan_that_rewrites_a_finished_step_is_refused(mechanism, tmp_path):
    plan = synthetic_guidewire_plan()
    q = plan.configurations_m_rad()
    rewritten = q.copy()
    rewritten[3, 1] += math.radians(15.0)  # step 3, already run, turned 15° more
    builder = DiagramBuilder()
    source = builder.AddSystem(_SwitchingSource(q, rewritten, 3.6, 1.0))
    with simulated_session(mechanism, tmp_path / "r.jsonl") as session:
        driver = builder.AddSystem(StepperDriver(plan, mechanism, period_s=0.5))
        for name in ("configuration_m_rad", "plan_step", "planned_configurations_m_rad"):
            builder.Connect(source.GetOutputPort(name), driver.GetInputPort(name))
        simulator = Simulator(builder.Build())
        driver.bind_session(simulator.get_mutable_context(), session)
        simulator.AdvanceTo(3.75)
        sent_before = sent_lines(session.log.path)
        with pytest.raises(PlanRefused, match="not where the boards finished plan step 3"):
            simulator.AdvanceTo(4.25)
        assert sent_lines(session.log.path) == sent_before
        program = build_program(plan, mechanism)
        at_step_3 = program.moves[program.last_move_of_step(3) - 1].boards[0].steps
        assert session.simulators['wire'].machine_steps()[:2] == at_step_3
