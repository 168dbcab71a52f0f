"""An open session with a GRBL controller: the serial client, its JSONL run log and, when there
is no robot, the simulated controller behind the pty. The caller opens it and closes it (a
`with` block), as a diagram's caller owns its Meshcat; `drake-cath execute` and the
StepperDriver run plans over it.
"""

import dataclasses
from pathlib import Path

from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.mechanism import Mechanism
from drake_cath.actuation.run_log import RunLog
from drake_cath.actuation.simulator import SimulatedGrblController
from drake_cath.core.errors import ActuationError

# The banner wait before a soft reset: an Uno boots in about 2 s after its port opens.
HARDWARE_BANNER_TIMEOUT_S = 2.5
SIMULATOR_BANNER_TIMEOUT_S = 0.3


@dataclasses.dataclass
class GrblSession:
    client: GrblClient  # connected
    log: RunLog
    simulator: SimulatedGrblController | None = None  # None: the client talks to the robot

    @property
    def hardware(self) -> bool:
        return self.simulator is None

    @property
    def port(self) -> str:
        return self.client.url

    def close(self):
        self.client.close()
        self.log.close()
        if self.simulator is not None:
            self.simulator.close()

    def __enter__(self) -> "GrblSession":
        return self

    def __exit__(self, *exc):
        self.close()


def open_session(mechanism: Mechanism, log_path, *, port: str | None = None, baud: int = 115200,
                 banner_timeout_s: float | None = None, simulator_time_scale: float = 0.1,
                 **session_fields) -> GrblSession:
    """Connects to the robot on `port`, or with `port=None` to a SimulatedGrblController
    loaded with the mechanism's GRBL settings (wall seconds per simulated second:
    `simulator_time_scale`). The log's first record is the `session` (`session_fields`, then
    the mechanism, port and whether it is the simulator); a failed connection is logged as
    `connect_failed` (nothing was sent), everything opened is closed, and the error raised."""
    simulator = None
    if port is None:
        simulator = SimulatedGrblController(mechanism.grbl_settings(),
                                            time_scale=simulator_time_scale).start()
    url = simulator.port if simulator else port
    log = RunLog(Path(log_path))
    log.write("session", **session_fields, mechanism=mechanism.path, port=url,
              simulator=simulator is not None)
    if banner_timeout_s is None:
        banner_timeout_s = SIMULATOR_BANNER_TIMEOUT_S if simulator else HARDWARE_BANNER_TIMEOUT_S
    client = GrblClient(url, baud=baud, log=log.serial_callback,
                        banner_timeout_s=banner_timeout_s)
    session = GrblSession(client, log, simulator)
    try:
        try:
            client.connect()
        except ActuationError as e:
            log.write("connect_failed", durable=True, message=str(e))
            raise
    except BaseException:
        session.close()
        raise
    return session
