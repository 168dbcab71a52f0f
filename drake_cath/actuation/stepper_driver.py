"""StepperDriver: the LeafSystem that executes plan steps on a robot's GRBL boards, or on
simulated boards with the same ports, over a GrblSession that its caller opened (the session
decides which, as `MakeHardwareStation`'s `hardware=True` switch does in `manipulation`).
The work is done by PlanRun (executor.py) on the Program from gcode.py, as `drake-cath
execute` does, so both send the same lines; this class only adapts the ports.

The System holds no session. The caller binds its open session to a Context
(`bind_session`), where it sits in an abstract parameter, so the session's owner and
lifetime stay the caller's and a Context is one run on one session.
"""

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_cath.actuation.executor import Confirm, PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.session import GrblSession
from drake_cath.core.errors import ActuationError
from drake_cath.core.plan_file import Plan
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
        self._program = build_program(plan, robot, feeds=feeds)  # refuses unsafe plans up front
        self._configurations = plan.configurations_m_rad()
        self._confirmed = operator_confirmed_at_v0
        self._confirm = confirm
        self._character_counting = character_counting
        width = self._configurations.shape[1]
        self._configuration_port = self.DeclareVectorInputPort("configuration_m_rad", width)
        self._plan_step_port = self.DeclareVectorInputPort("plan_step", 1)
        self._session_index = self.DeclareAbstractParameter(AbstractValue.Make(SessionBinding()))
        self._step_done_index = self.DeclareDiscreteState(np.array([-1.0]))
        self._measured_index = self.DeclareDiscreteState(self._configurations[0])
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

    def _update(self, context, discrete_state):
        step = int(round(self._plan_step_port.Eval(context)[0]))
        configuration = self._configuration_port.Eval(context)
        done = int(context.get_discrete_state(self._step_done_index).GetAtIndex(0))
        if step == done:
            return
        last = len(self._configurations) - 1
        if not 0 <= step <= last:
            raise PlanRefused(f"plan_step {step} is not a step of the plan (0..{last}).")
        planned = self._configurations[step]
        if not np.allclose(configuration, planned, rtol=0, atol=1e-9):
            raise PlanRefused(f"configuration_m_rad {np.round(configuration, 6).tolist()} is not "
                              f"plan step {step}'s {np.round(planned, 6).tolist()}; the "
                              "StepperDriver only executes plan steps.")
        if step < done:
            raise PlanRefused(f"plan step {step} after step {done}: plan steps run forward only.")
        session = self._session(context)
        run = PlanRun(self._program, session.clients, session.log,
                      character_counting=self._character_counting,
                      ack_margin_s=session.ack_margin_s)
        if done < 0:
            self._start_run(run, session)
        else:
            run.last_done_move = self._program.last_move_of_step(done)
        if step > 0:
            run.run(run.last_done_move + 1, self._program.last_move_of_step(step))
        discrete_state.get_mutable_vector(self._step_done_index).SetAtIndex(0, step)
        if run.wpos:  # the boards' positions at the last sub-step, as logged
            discrete_state.get_mutable_vector(self._measured_index).SetFromVector(
                self._measured(run.wpos, self._program.offsets(run.last_done_move)))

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
