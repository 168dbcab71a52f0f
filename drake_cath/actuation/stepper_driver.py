"""StepperDriver: the LeafSystem that executes plan steps on a robot's GRBL boards, or on
simulated boards with the same ports, over a GrblSession that its caller opened (the session
decides which, as `MakeHardwareStation`'s `hardware=True` switch does in `manipulation`).
The work is done by PlanRun (executor.py) on the Program from gcode.py, as `drake-cath
execute` does, so both send the same lines; this class only adapts the ports.

The System holds no session. The caller binds its open session to a Context
(`bind_session`), where it sits in an abstract parameter, so the session's owner and
lifetime stay the caller's and a Context is one run on one session.
"""

import dataclasses
import math
import zlib

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_cath.actuation.executor import Confirm, PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.session import GrblSession
from drake_cath.core.errors import ActuationError
from drake_cath.core.plan_file import Plan, PlanStep
from drake_cath.core.regrip import record_stages
from drake_cath.core.robot import INSERTION, Robot
from drake_cath.core.units import MM


class SessionBinding:
    """A Context's reference to the caller's open session. Drake deep-copies abstract values
    when it clones a Context; a clone must name the same boards, not copies of them."""

    def __init__(self, session: GrblSession | None = None):
        self.session = session

    def __deepcopy__(self, memo):
        return self


class StepperDriver(LeafSystem):
    """Executes the plan's steps on every board of the session bound to the Context, one
    step (its quasi-static sub-steps) per change of `plan_step`.

    .. pydrake_system::

        name: StepperDriver
        input_ports:
        - configuration_m_rad
        - plan_step
        - planned_configurations_m_rad (optional)
        output_ports:
        - step_done
        - measured_configuration_m_rad

    `configuration_m_rad` is [insertion_1 (m), rotation_1 (rad), insertion_2, ...] for every
    plan tool, innermost first, as the PlanSource outputs it, and `plan_step` a 1-vector.
    `step_done` is the last plan step every board finished (acknowledged by `G4 P0`; -1
    before the run starts) and `measured_configuration_m_rad` the same layout as the input,
    the driven degrees of freedom from the boards' positions and the others at V(0). Both are
    discrete state: a Context is one run, and its first update zeroes every board at V(0), so
    a new Context starts a new run from V(0). The driver only ever executes plan steps: a
    configuration that is not exactly the plan's configuration at `plan_step` raises
    PlanRefused.

    A plan that changes during the run (a closed loop's replans): connect the optional
    abstract input `planned_configurations_m_rad`, the whole sequence of plan steps from V(0)
    (num_steps, width) as the PlanSource plays it. Each new sequence is a new plan on the
    constructor's plan's tools and segment length; it is checked whole against the robot's
    limits (build_program) before any of its steps is sent, must start at the same V(0) and
    pass through the configuration of the last step the boards finished (so its remaining
    moves start where the boards are), and its change is logged (an `event`).

    The caller opens the session (see session.py), binds it with `bind_session(context,
    session)` before the first update, and closes it after the run. On the robot
    (`session.hardware`) the operator puts it at V(0) before each run and says so, with
    `operator_confirmed_at_v0=True` or by answering `confirm` (asked the executor's V(0)
    question; on simulated boards without `confirm` the answer is yes). `feeds` and
    `character_counting` are the executor's options (build_program, PlanRun).
    """

    def __init__(self, plan: Plan, robot: Robot, *, operator_confirmed_at_v0: bool = False,
                 confirm: Confirm | None = None, feeds: dict[str, float] | None = None,
                 character_counting: bool = False, period_s: float = 0.05):
        super().__init__()
        self._plan = plan
        self._feeds = feeds
        self._program = build_program(plan, robot, feeds=feeds)  # refuses unsafe plans up front
        self._configurations = plan.configurations_m_rad()
        self._programs = {self._configurations.tobytes(): self._program}
        self._confirmed = operator_confirmed_at_v0
        self._confirm = confirm
        self._character_counting = character_counting
        width = self._configurations.shape[1]
        self._configuration_port = self.DeclareVectorInputPort("configuration_m_rad", width)
        self._plan_step_port = self.DeclareVectorInputPort("plan_step", 1)
        self._planned_port = self.DeclareAbstractInputPort(
            "planned_configurations_m_rad", AbstractValue.Make(self._configurations))
        self._session_index = self.DeclareAbstractParameter(AbstractValue.Make(SessionBinding()))
        self._step_done_index = self.DeclareDiscreteState(np.array([-1.0]))
        self._measured_index = self.DeclareDiscreteState(self._configurations[0])
        # The finished step's exact configuration (every later plan must pass through it)
        # and its plan's checksum (a change of plan is logged once).
        self._done_configuration_index = self.DeclareDiscreteState(self._configurations[0])
        self._plan_key_index = self.DeclareDiscreteState(
            np.array([float(self._key(self._configurations))]))
        self.DeclareStateOutputPort("step_done", self._step_done_index)
        self.DeclareStateOutputPort("measured_configuration_m_rad", self._measured_index)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def bind_session(self, context, session: GrblSession):
        """Runs this driver in `context` (its own or the root Context) on `session`."""
        robot = self._program.robot
        if (session.robot.name, session.robot.dofs()) != (robot.name, robot.dofs()):
            raise ActuationError(f"the session is for the robot {session.robot.path}, the "
                                 f"StepperDriver for {robot.path}; open the "
                                 "session on the driver's robot.")
        mine = self.GetMyMutableContextFromRoot(context)
        mine.get_mutable_abstract_parameter(self._session_index).set_value(
            SessionBinding(session))

    def _session(self, context) -> GrblSession:
        session = context.get_abstract_parameter(self._session_index).get_value().session
        if session is None:
            raise ActuationError("StepperDriver: no session bound to this Context; call "
                                 "driver.bind_session(context, session) before running it.")
        return session

    @staticmethod
    def _key(configurations) -> int:
        return zlib.crc32(np.ascontiguousarray(configurations, float).tobytes())

    def plan_of(self, configurations) -> Plan:
        """The plan file of a sequence of configurations on this driver's plan's tools."""
        l_mm = self._plan.segment_length_mm
        steps = []
        for k, row in enumerate(np.asarray(configurations, float)):
            segments = [row[2 * j] / (l_mm * MM) for j in range(len(self._plan.tools))]
            whole = [int(round(m)) for m in segments]
            if any(abs(m - w) > 1e-6 for m, w in zip(segments, whole)):
                raise PlanRefused(f"plan step {k} inserts {np.round(row[0::2] / MM, 6).tolist()}"
                                  f" mm, not whole {l_mm} mm segments; refused.")
            steps.append(PlanStep(whole, [m * l_mm for m in whole],
                                  [math.degrees(t) for t in row[1::2]], [math.nan] * 3))
        plan = dataclasses.replace(self._plan, steps=steps)
        # The stages and re-grips as a plan file records them, so a new plan past the travel
        # re-grips as the plan builder's would, from the same V(0).
        record_stages(plan, self._program.robot)
        return plan

    def _program_for(self, configurations):
        key = np.ascontiguousarray(configurations, float).tobytes()
        if key not in self._programs:
            if not np.allclose(configurations[0], self._configurations[0], rtol=0, atol=1e-12):
                raise PlanRefused("the new plan does not start at the V(0) the boards were "
                                  "zeroed at; refused before any motion.")
            self._programs[key] = build_program(self.plan_of(configurations),
                                                self._program.robot, feeds=self._feeds)
        return self._key(configurations), self._programs[key]

    def _update(self, context, discrete_state):
        step = int(round(self._plan_step_port.Eval(context)[0]))
        configuration = self._configuration_port.Eval(context)
        done = int(context.get_discrete_state(self._step_done_index).GetAtIndex(0))
        if step == done:
            return
        configurations = np.asarray(self._planned_port.Eval(context), float) \
            if self._planned_port.HasValue(context) else self._configurations
        last = len(configurations) - 1
        if not 0 <= step <= last:
            raise PlanRefused(f"plan_step {step} is not a step of the plan (0..{last}).")
        planned = configurations[step]
        if not np.allclose(configuration, planned, rtol=0, atol=1e-9):
            raise PlanRefused(f"configuration_m_rad {np.round(configuration, 6).tolist()} is not "
                              f"plan step {step}'s {np.round(planned, 6).tolist()}; the "
                              "StepperDriver only executes plan steps.")
        if step < done:
            raise PlanRefused(f"plan step {step} after step {done}: plan steps run forward only.")
        key, program = self._program_for(configurations)  # checked whole before any motion
        changed = done >= 0 and key != int(
            context.get_discrete_state(self._plan_key_index).GetAtIndex(0))
        if done >= 0:  # whatever the checksum says, the plan must go on from the boards
            here = context.get_discrete_state(self._done_configuration_index).get_value()
            if not np.allclose(configurations[done], here, rtol=0, atol=1e-12):
                raise PlanRefused(f"the new plan's step {done} is not where the boards finished "
                                  f"plan step {done}; the StepperDriver only continues a plan "
                                  "from where the tools are.")
        session = self._session(context)
        run = PlanRun(program, session.clients, session.log,
                      character_counting=self._character_counting,
                      ack_margin_s=session.ack_margin_s)
        if changed:
            session.log.write("event", text=f"new plan after step {done}: {last} steps "
                              f"({program.num_moves} sub-steps), checked against the robot's "
                              "limits")
        if done < 0:
            self._start_run(run, session)
        else:
            run.last_done_move = program.last_move_of_step(done)
        if step > 0:
            run.run(run.last_done_move + 1, program.last_move_of_step(step))
        discrete_state.get_mutable_vector(self._step_done_index).SetAtIndex(0, step)
        discrete_state.get_mutable_vector(self._done_configuration_index).SetFromVector(planned)
        discrete_state.get_mutable_vector(self._plan_key_index).SetAtIndex(0, float(key))
        if run.wpos:  # the boards' positions at the last sub-step, as logged
            discrete_state.get_mutable_vector(self._measured_index).SetFromVector(
                self._measured(run.wpos, program.offsets(run.last_done_move)))

    def stop(self, context, reason: str):
        """Ends a run before its plan's last step (e.g. a closed loop that stopped): every
        board stopped and reset as on a fault, where each stopped logged (`stop`)."""
        session = self._session(self.GetMyContextFromRoot(context))
        PlanRun(self._program, session.clients, session.log).stop_all(reason)

    def _measured(self, wpos: dict[str, list[float]], offsets: dict) -> np.ndarray:
        p, q = self._program, self._configurations[0].copy()
        for c in p.robot.controllers:
            for a, value, offset in zip(c.axes, wpos[c.name], offsets[c.name]):
                j = p.tool_names.index(a.tool)
                if a.dof == INSERTION:  # the stage, plus what its re-grips shifted it by
                    q[2 * j] = (p.start_insertion_mm[j] + value + offset) * MM
                else:
                    q[2 * j + 1] = math.radians(p.start_rotation_deg[j] + value)
        return q

    def _start_run(self, run: PlanRun, session: GrblSession):
        """Checks every board's settings and zeroes it at V(0)."""
        confirm = self._confirm
        if confirm is None:
            if session.hardware and not self._confirmed:
                raise ActuationError("StepperDriver on the robot: put it at V(0) and pass "
                                     "operator_confirmed_at_v0=True; nothing was moved.")
            confirm = lambda question: True  # noqa: E731
        run.require_settings()
        run.prepare(None, False, confirm=confirm)
