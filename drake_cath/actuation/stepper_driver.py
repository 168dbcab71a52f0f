"""StepperDriver: the LeafSystem that executes plan steps on the GRBL robot, or on the
simulated controller with the same ports, over a GrblSession that its caller opened (the
session decides which, as `MakeHardwareStation`'s `hardware=True` switch does in
`manipulation`). The work is done by PlanRun (executor.py) on the Program from gcode.py; this
class only adapts the ports.
"""

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_cath.actuation.executor import PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.mechanism import Mechanism
from drake_cath.actuation.session import GrblSession
from drake_cath.core.errors import ActuationError
from drake_cath.core.plan_file import Plan
from drake_cath.core.units import MM


def plan_configurations_m_rad(plan: Plan) -> np.ndarray:
    """(num_steps, 2 * num_tools): each step's [insertion (m, δ = M·l), rotation (rad)] per tool."""
    rows = []
    for step in plan.steps:
        row = []
        for segments, rotation in zip(step.segments, step.rotation_deg):
            row += [segments * plan.segment_length_mm * MM, math.radians(rotation)]
        rows.append(row)
    return np.array(rows)


class StepperDriver(LeafSystem):
    """Executes the plan's steps on the controller of `session`, one step per change of
    `plan_step`.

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
    `step_done` is the last plan step the controller finished (acknowledged by `G4 P0`; -1
    before the run starts) and `measured_configuration_m_rad` the driven tool's insertion and
    rotation from the controller's MPos. Both are discrete state: a Context is one run, and
    its first update zeroes the controller at V(0), so a new Context starts a new run from
    V(0). The driver only ever executes plan steps: a configuration that is not exactly the
    plan's configuration at `plan_step` raises PlanRefused.

    The caller owns `session` (open, connected; see session.py) and closes it after the run.
    On the robot (`session.hardware`) the operator puts it at V(0) before each run and says so
    with `operator_confirmed_at_v0=True`.
    """

    def __init__(self, plan: Plan, mechanism: Mechanism, session: GrblSession, *,
                 operator_confirmed_at_v0: bool = False, period_s: float = 0.05):
        super().__init__()
        self._program = build_program(plan, mechanism)  # refuses unsafe plans up front
        self._configurations = plan_configurations_m_rad(plan)
        self._session = session
        self._confirmed = operator_confirmed_at_v0 or not session.hardware
        width = self._configurations.shape[1]
        self._configuration_port = self.DeclareVectorInputPort("configuration_m_rad", width)
        self._plan_step_port = self.DeclareVectorInputPort("plan_step", 1)
        self._step_done_index = self.DeclareDiscreteState(np.array([-1.0]))
        tool = self._program.tool_index
        self._measured_index = self.DeclareDiscreteState(
            self._configurations[0, 2 * tool:2 * tool + 2])
        self.DeclareStateOutputPort("step_done", self._step_done_index)
        self.DeclareStateOutputPort("measured_configuration_m_rad", self._measured_index)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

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
        client = self._session.client
        run = PlanRun(self._program, client, self._session.log)
        if done < 0:
            self._start_run(run)
        else:
            run.last_done_step = done
        if step > 0:
            run.run(max(done, 0) + 1, step)
        x, y = client.work_position(client.status())[:2]
        discrete_state.get_mutable_vector(self._step_done_index).SetAtIndex(0, step)
        discrete_state.get_mutable_vector(self._measured_index).SetFromVector(
            [(self._program.start_insertion_mm + x) * MM,
             math.radians(self._program.start_rotation_deg + y)])

    def _start_run(self, run: PlanRun):
        """Checks the controller's settings and zeroes it at V(0)."""
        if not self._confirmed:
            raise ActuationError("StepperDriver on the robot: put it at V(0) and pass "
                                 "operator_confirmed_at_v0=True; nothing was moved.")
        run.require_settings()
        run.prepare(None, False, confirm=lambda question: True)
