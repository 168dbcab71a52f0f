"""StepperDriver: the LeafSystem that executes plan steps on the GRBL robot, or on the
simulated controller with the same ports (`hardware=False`, like `MakeHardwareStation`'s
`hardware=True` switch in `manipulation`).

Inputs: `configuration_m_rad` ([insertion_1 m, rotation_1 rad, insertion_2, ...] for every
plan tool, innermost first, as the PlanSource outputs it) and `plan_step` (a 1-vector).
Outputs: `step_done` (the last plan step the controller finished, acknowledged by `G4 P0`)
and `measured_configuration_m_rad` (the driven tool's insertion and rotation from the
controller's MPos). It only ever executes plan steps: a configuration that is not exactly
the plan's configuration at `plan_step` raises PlanRefused. The work is done by
PlanRun (executor.py) on the Program from gcode.py; this class only adapts the ports.
"""

import math
import tempfile
from pathlib import Path

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_cath.actuation.executor import PlanRun
from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.mechanism import Mechanism
from drake_cath.actuation.run_log import RunLog
from drake_cath.actuation.simulator import SimulatedGrblController
from drake_cath.core.errors import ActuationError
from drake_cath.core.plan_file import Plan

MM = 1e-3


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
    def __init__(self, plan: Plan, mechanism: Mechanism, *, hardware: bool = False,
                 port: str | None = None, baud: int = 115200, log_path=None,
                 operator_confirmed_at_v0: bool = False, simulator_time_scale: float = 0.05,
                 period_s: float = 0.05):
        super().__init__()
        if hardware and not port:
            raise ActuationError("StepperDriver(hardware=True) needs port=, e.g. /dev/ttyACM0.")
        self._program = build_program(plan, mechanism)  # refuses unsafe plans up front
        self._configurations = plan_configurations_m_rad(plan)
        self._hardware, self._port, self._baud = hardware, port, baud
        self._confirmed = operator_confirmed_at_v0 or not hardware
        self._mechanism, self._time_scale = mechanism, simulator_time_scale
        self._log_path = Path(log_path) if log_path else None
        self._simulator = self._client = self._run = self._log = None
        width = self._configurations.shape[1]
        self._configuration_port = self.DeclareVectorInputPort("configuration_m_rad", width)
        self._plan_step_port = self.DeclareVectorInputPort("plan_step", 1)
        self._step_done_index = self.DeclareDiscreteState(np.array([-1.0]))
        tool = self._program.tool_index
        self._measured_index = self.DeclareDiscreteState(self._configurations[0, 2 * tool:2 * tool + 2])
        self.DeclareStateOutputPort("step_done", self._step_done_index)
        self.DeclareStateOutputPort("measured_configuration_m_rad", self._measured_index)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    @property
    def simulator(self) -> SimulatedGrblController | None:
        """The simulated controller when hardware=False (after the first update)."""
        return self._simulator

    def _update(self, context, discrete_state):
        step = int(round(self._plan_step_port.Eval(context)[0]))
        configuration = self._configuration_port.Eval(context)
        done = int(context.get_discrete_state(self._step_done_index).GetAtIndex(0))
        if step == done:
            return
        last = len(self._configurations) - 1
        if not 0 <= step <= last:
            raise PlanRefused(f"plan_step {step} is not a step of the plan (0..{last}).")
        if not np.allclose(configuration, self._configurations[step], rtol=0, atol=1e-9):
            raise PlanRefused(f"configuration_m_rad {np.round(configuration, 6).tolist()} is not "
                              f"plan step {step}'s {np.round(self._configurations[step], 6).tolist()}"
                              "; the StepperDriver only executes plan steps.")
        if step < done:
            raise PlanRefused(f"plan step {step} after step {done}: plan steps run forward only.")
        run = self._session()
        if step > 0:
            run.run(max(done, 0) + 1, step)
        status = self._client.status()
        x, y = self._client.work_position(status)[:2]
        discrete_state.get_mutable_vector(self._step_done_index).SetAtIndex(0, step)
        discrete_state.get_mutable_vector(self._measured_index).SetFromVector(
            [(self._program.start_insertion_mm + x) * MM,
             math.radians(self._program.start_rotation_deg + y)])

    def _session(self) -> PlanRun:
        """Connects and zeroes at V(0) on first use."""
        if self._run is not None:
            return self._run
        if not self._confirmed:
            raise ActuationError("StepperDriver(hardware=True): put the robot at V(0) and pass "
                                 "operator_confirmed_at_v0=True; nothing was moved.")
        if self._hardware:
            port = self._port
        else:
            self._simulator = SimulatedGrblController(self._mechanism.grbl_settings(),
                                                      time_scale=self._time_scale).start()
            port = self._simulator.port
        log_path = self._log_path or Path(tempfile.mkdtemp(prefix="stepper_driver_")) / "run.jsonl"
        self._log = RunLog(log_path)
        self._log.write("session", plan=None, port=port, simulator=not self._hardware,
                        mechanism=self._mechanism.path, source="StepperDriver")
        self._client = GrblClient(port, baud=self._baud, log=self._log.serial_callback,
                                  banner_timeout_s=2.5 if self._hardware else 0.2)
        self._client.connect()
        self._run = PlanRun(self._program, self._client, self._log)
        self._run.require_settings()
        self._run.prepare(None, False, confirm=lambda question: True)
        return self._run

    @property
    def log_path(self) -> Path | None:
        return self._log.path if self._log else None

    def close(self):
        for thing in (self._client, self._log, self._simulator):
            if thing is not None:
                thing.close()
