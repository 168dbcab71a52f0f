"""An open session with a robot's GRBL boards: one serial client per board, the one JSONL run
log they all write to and, when there is no robot, the simulated controller behind each pty.
The caller opens it and closes it (a `with` block), as a diagram's caller owns its Meshcat;
`drake-cath execute` and the StepperDriver run plans over it.
"""

import dataclasses
from pathlib import Path

from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.grbl_settings import controller_settings
from drake_cath.actuation.run_log import RunLog
from drake_cath.actuation.simulator import SimulatedGrblController
from drake_cath.core.errors import ActuationError
from drake_cath.core.robot import Robot

# The banner wait before a soft reset: an Uno boots in about 2 s after its port opens.
HARDWARE_BANNER_TIMEOUT_S = 2.5
SIMULATOR_BANNER_TIMEOUT_S = 0.3
# Added to every acknowledgement's wait: a line's `ok` within this, a sub-step's `G4 P0`
# within twice its estimated time plus this (raise it for a slow controller or link).
DEFAULT_ACK_MARGIN_S = 5.0


@dataclasses.dataclass
class GrblSession:
    robot: Robot
    clients: dict[str, GrblClient]  # connected, by controller name
    log: RunLog
    simulators: dict[str, SimulatedGrblController]  # empty: the clients talk to the robot
    ack_margin_s: float = DEFAULT_ACK_MARGIN_S

    @property
    def hardware(self) -> bool:
        return not self.simulators

    @property
    def ports(self) -> dict[str, str]:
        return {name: client.url for name, client in self.clients.items()}

    def close(self):
        for client in self.clients.values():
            client.close()
        self.log.close()
        for simulator in self.simulators.values():
            simulator.close()

    def __enter__(self) -> "GrblSession":
        return self

    def __exit__(self, *exc):
        self.close()


def open_session(robot: Robot, log_path, *, ports: dict[str, str] | None = None,
                 baud: int = 115200, banner_timeout_s: float | None = None,
                 simulator_time_scale: float = 0.1, ack_margin_s: float = DEFAULT_ACK_MARGIN_S,
                 **session_fields) -> GrblSession:
    """Connects to every board of `robot` on `ports` (controller name -> port), or with
    `ports=None` to one SimulatedGrblController per board loaded with its GRBL settings (wall
    seconds per simulated second: `simulator_time_scale`). The log's first record is the
    `session` (`session_fields`, the robot, the ports and whether they are simulators); a
    failed connection is logged as `connect_failed` (nothing was sent), everything opened is
    closed, and the error raised."""
    names = [c.name for c in robot.controllers]
    simulators = {}
    if ports is None:
        for c in robot.controllers:
            simulators[c.name] = SimulatedGrblController(
                controller_settings(robot, c), time_scale=simulator_time_scale).start()
        ports = {name: sim.port for name, sim in simulators.items()}
    elif sorted(ports) != sorted(names):
        for sim in simulators.values():
            sim.close()
        raise ActuationError(f"the robot {robot.name} has boards {names}; give one port each "
                             f"(--port NAME=PORT), not {sorted(ports)}.")
    log = RunLog(Path(log_path))
    log.write("session", **session_fields, robot=robot.path, robot_sha256=robot.sha256(),
              ports=ports, simulator=bool(simulators))
    if banner_timeout_s is None:
        banner_timeout_s = SIMULATOR_BANNER_TIMEOUT_S if simulators else \
            HARDWARE_BANNER_TIMEOUT_S
    clients = {name: GrblClient(ports[name], baud=baud, log=log.serial_callback(name),
                                banner_timeout_s=banner_timeout_s,
                                response_timeout_s=ack_margin_s + 5.0) for name in names}
    session = GrblSession(robot, clients, log, simulators, ack_margin_s)
    try:
        for name, client in clients.items():
            try:
                client.connect()
            except ActuationError as e:
                log.write("connect_failed", durable=True, board=name, message=str(e))
                e.args = (f"board '{name}': {e}",)
                raise
    except BaseException:
        session.close()
        raise
    return session
