"""The SimulatedGrblController answers as GRBL 1.1h does, checked over its pty with pyserial.

Each row of BEHAVIOURS names a behaviour, where GRBL 1.1h defines it (gnea/grbl: the source
file and function, or the doc/markdown page), and the check. Then the two host defects the
firmware-like timing exposes: the reset lost in the ALARM:1 window, and the connect-time reset
that stops a moving board.
"""

import json
import time
from pathlib import Path

import pytest
import serial

from drake_cath.actuation.gcode import axis_time_s
from drake_cath.actuation.grbl_client import GrblClient
from drake_cath.actuation.grbl_codes import GrblAlarm
from drake_cath.actuation.grbl_settings import controller_settings, load_checked_robot
from drake_cath.actuation.simulator import BANNER, SimulatedGrblController, SimulatorFaults
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan
from drake_cath.cli import main

REPO = Path(__file__).resolve().parents[1]
PAPER_ROBOT = load_checked_robot(REPO / "hardware" / "paper_guidewire_robot.yaml")
PAPER = controller_settings(PAPER_ROBOT, PAPER_ROBOT.controllers[0])  # $1=255


class Wire:
    """A raw pyserial connection: what the simulator writes, line by line, with arrival times."""

    def __init__(self, port: str):
        self.serial = serial.Serial(port, 115200, timeout=0.005)
        self.buffer = b""
        self.seen: list[tuple[float, str]] = []

    def close(self):
        self.serial.close()

    def write(self, data: bytes | str):
        self.serial.write(data.encode("ascii") if isinstance(data, str) else data)

    def read_lines(self, until=None, timeout_s: float = 2.0) -> list[tuple[float, str]]:
        """Lines (time, text) until one satisfies `until`, or all that come in `timeout_s`."""
        out, deadline = [], time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.buffer += self.serial.read(4096)
            while b"\n" in self.buffer:
                raw, self.buffer = self.buffer.split(b"\n", 1)
                line = (time.monotonic(), raw.decode("ascii").rstrip("\r"))
                out.append(line)
                self.seen.append(line)
                if until is not None and until(line[1]):
                    return out
        return out

    def ask(self, line: str, timeout_s: float = 2.0) -> list[str]:
        """Sends one line; everything GRBL answers up to and including its ok/error."""
        self.write(line + "\n")
        got = self.read_lines(lambda t: t == "ok" or t.startswith("error:"), timeout_s)
        return [text for _, text in got]

    def status(self, timeout_s: float = 1.0) -> str:
        self.write("?")
        got = self.read_lines(lambda t: t.startswith("<"), timeout_s)
        return got[-1][1] if got and got[-1][1].startswith("<") else ""

    def wait_state(self, prefix: str, timeout_s: float = 5.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            report = self.status()
            if report.startswith("<" + prefix):
                return report
            time.sleep(0.01)
        raise AssertionError(f"no <{prefix}... within {timeout_s} s")


def fields(report: str) -> dict[str, str]:
    parts = report.strip("<>").split("|")
    return {"state": parts[0], **dict(p.split(":", 1) for p in parts[1:])}


@pytest.fixture
def board():
    """A simulated board with the paper robot's settings, just reset (opening a port flushes
    what came before, the power-up banner too)."""
    with SimulatedGrblController(PAPER, time_scale=0.05) as sim:
        wire = Wire(sim.port)
        wire.write(b"\x18")
        wire.read_lines(lambda t: t == BANNER)
        yield sim, wire
        wire.close()


def start_move(wire, line="G1 X20 F60"):  # 20 s of simulated motion, 1 s of wall time
    assert wire.ask("G21 G90 G94") == ["ok"]
    assert wire.ask(line) == ["ok"]
    wire.wait_state("Run")


# -- the behaviour table ----------------------------------------------------------------------

def check_banner(sim, wire):
    sim.power_cycle()
    raw = b""
    deadline = time.monotonic() + 1
    while time.monotonic() < deadline and not raw.endswith(b"help]\r\n"):
        raw += wire.serial.read(64)
    assert raw == b"\r\nGrbl 1.1h ['$' for help]\r\n"
    wire.write(b"\x18")
    assert [t for _, t in wire.read_lines(lambda t: t == BANNER)] == ["", BANNER]


def check_settings_dump(sim, wire):
    stock = SimulatedGrblController()  # DEFAULTS_GENERIC; only its line interpreter is used
    out = []
    stock._write_line = out.append
    stock._report_settings()
    assert out == ["$0=10", "$1=25", "$2=0", "$3=0", "$4=0", "$5=0", "$6=0", "$10=1",
                   "$11=0.010", "$12=0.002", "$13=0", "$20=0", "$21=0", "$22=0", "$23=0",
                   "$24=25.000", "$25=500.000", "$26=250", "$27=1.000", "$30=1000", "$31=0",
                   "$32=0", "$100=250.000", "$101=250.000", "$102=250.000", "$110=500.000",
                   "$111=500.000", "$112=500.000", "$120=10.000", "$121=10.000", "$122=10.000",
                   "$130=200.000", "$131=200.000", "$132=200.000"]
    answer = wire.ask("$$")
    assert answer[-1] == "ok" and "$100=3200.000" in answer and "$101=1.333" in answer
    assert wire.ask("$1=255.9") == ["ok"] and "$1=255" in wire.ask("$$")  # uint8: truncated
    assert wire.ask("$0=2") == ["error:6"] and wire.ask("$100=-1") == ["error:4"]
    assert wire.ask("$7=1") == ["error:3"] and wire.ask("$20=1") == ["error:10"]


def check_settings_dump_blocked_in_a_cycle(sim, wire):
    start_move(wire)
    assert wire.ask("$$") == ["error:8"]


def check_mpos_wpos_by_setting_10(sim, wire):
    assert wire.ask("G10 L2 P1 X1.5 Y-2") == ["ok"]
    report = fields(wire.status())
    assert report["MPos"] == "0.000,0.000,0.000" and report["WCO"] == "1.500,-2.000,0.000"
    assert wire.ask("$10=0") == ["ok"]
    report = fields(wire.status())
    assert "MPos" not in report and report["WPos"] == "-1.500,2.000,0.000"
    assert wire.ask("$10=3") == ["ok"]
    assert fields(wire.status())["Bf"] == "15,128"  # free planner blocks, free RX bytes


def check_wco_and_ov_refresh(sim, wire):
    wire.write(b"\x18")
    wire.read_lines(lambda t: t == BANNER)
    reports = [fields(wire.status()) for _ in range(22)]
    wco = [k for k, r in enumerate(reports) if "WCO" in r]
    ov = [k for k, r in enumerate(reports) if "Ov" in r]
    assert wco == [0, 10, 20] and ov == [1, 11, 21]  # idle: every 10, Ov one after WCO
    assert reports[1]["Ov"] == "100,100,100" and reports[0]["FS"] == "0,0"
    assert wire.ask("G10 L20 P1 X0") == ["ok"]
    assert "WCO" in fields(wire.status())  # a WCO change is reported at once
    start_move(wire)
    busy = [fields(wire.status()) for _ in range(61)]
    assert all(r["state"] == "Run" for r in busy)
    wco = [k for k, r in enumerate(busy) if "WCO" in r]
    assert len(wco) >= 2 and {b - a for a, b in zip(wco, wco[1:])} == {30}  # busy: every 30
    assert not any("WCO" in r and "Ov" in r for r in busy)


def check_instantaneous_feed(sim, wire):
    sim.time_scale = 0.2
    assert wire.ask("G21 G90 G94") == ["ok"] and wire.ask("G1 X4 F150") == ["ok"]
    speeds = []
    while not (report := fields(wire.status()))["state"] == "Idle":
        speeds.append(float(report["FS"].split(",")[0]))
    assert speeds[0] < 150 and max(speeds) == 150  # ramps up at $120, cruises at F
    assert any(0 < s < 150 for s in speeds[speeds.index(150):])  # and ramps down


def check_ok_and_error_per_line(sim, wire):
    assert wire.ask("G21") == ["ok"] and wire.ask("") == ["ok"]
    assert wire.ask("G1 X1") == ["error:22"]  # no feed rate yet
    assert wire.ask("G21 G20") == ["error:21"] and wire.ask("G1 X1 X2 F1") == ["error:25"]
    assert wire.ask("$Q") == ["error:3"] and wire.ask("X") == ["error:2"]
    assert wire.ask("G4 P0 " + "(" + "c" * 100 + ")") == ["ok"]  # comments do not count
    assert wire.ask("G4 P0 X" + "0" * 80) == ["error:11"] and wire.ask("1X") == ["error:1"]
    wire.write("G21\r\n")  # '\r' and '\n' each end a line: two oks
    assert [t for _, t in wire.read_lines(timeout_s=0.3)] == ["ok", "ok"]


def check_alarm_locks_gcode(sim, wire):
    start_move(wire)
    wire.write(b"\x18")
    wire.read_lines(lambda t: t == "[MSG:'$H'|'$X' to unlock]")
    assert fields(wire.status())["state"] == "Alarm"
    assert wire.ask("G1 X1 F60") == ["error:9"] and wire.ask("G21") == ["error:9"]
    assert wire.ask("$G")[-1] == "ok" and wire.ask("$$")[-1] == "ok"  # '$' still works


def check_ngc_parameters_only_idle_or_alarm(sim, wire):
    answer = wire.ask("$#")
    assert answer[0] == "[G54:0.000,0.000,0.000]" and answer[-3:] == [
        "[TLO:0.000]", "[PRB:0.000,0.000,0.000:0]", "ok"]
    start_move(wire)
    assert wire.ask("$#") == ["error:8"]
    wire.write(b"!")
    wire.wait_state("Hold:0")
    assert wire.ask("$#", timeout_s=0.3) == []  # a hold suspends the main program...
    wire.write(b"\x18")  # ...and the reset flushes the unread line, unanswered
    got = [t for _, t in wire.read_lines(lambda t: t == BANNER)]
    assert got == ["", BANNER]
    assert wire.ask("$#")[-1] == "ok"


def check_unlock(sim, wire):
    assert wire.ask("$X") == ["ok"]  # no effect outside an alarm
    start_move(wire)
    wire.write(b"\x18")
    wire.read_lines(lambda t: t == "[MSG:'$H'|'$X' to unlock]")
    assert wire.ask("$X") == ["[MSG:Caution: Unlocked]", "ok"]
    assert fields(wire.status())["state"] == "Idle"


def check_reset_in_motion(sim, wire):
    start_move(wire)
    wire.write("G4 P0\n")  # waits for the move: the line the reset interrupts
    time.sleep(0.05)
    sent = time.monotonic()
    wire.write(b"\x18")
    wire.write(b"?")  # not answered: the reset discards it
    got = wire.read_lines(lambda t: t == "[MSG:'$H'|'$X' to unlock]")
    texts = [t for _, t in got]
    assert texts == ["ALARM:3", "ok", "", BANNER, "[MSG:'$H'|'$X' to unlock]"]
    alarm_at, banner_at = got[0][0] - sent, got[3][0] - sent
    assert 0.24 <= alarm_at <= 0.4  # st_go_idle's $1=255 ms dwell
    assert 0.74 <= banner_at <= 0.95  # then report_alarm_message's 500 ms
    assert fields(wire.status())["state"] == "Alarm" and not sim.is_moving()


def check_reset_when_stopped(sim, wire):
    start_move(wire)
    wire.write(b"!")
    held = fields(wire.wait_state("Hold:0"))["MPos"]
    sent = time.monotonic()
    wire.write(b"\x18")
    got = wire.read_lines(lambda t: t == BANNER)
    assert [t for _, t in got] == ["", BANNER] and got[-1][0] - sent < 0.1
    report = fields(wire.status())
    assert report["state"] == "Idle" and report["MPos"] == held  # step counters kept


def check_alarm_1_window(sim, wire):
    sim.faults.alarm_on_motion_line, sim.faults.alarm_code = 1, 1
    assert wire.ask("G21 G90 G94") == ["ok"] and wire.ask("G1 X1 F60") == ["ok"]
    got = wire.read_lines(lambda t: t == "ALARM:1")
    assert got[-1][1] == "ALARM:1"
    wire.write(b"\x18")  # inside the 500 ms window: dropped
    got = wire.read_lines(lambda t: t == "[MSG:Reset to continue]")
    assert [t for _, t in got] == ["[MSG:Reset to continue]"]
    assert 0.45 <= got[-1][0] - wire.seen[-2][0] <= 0.65
    assert sim.awaiting_reset and wire.status(timeout_s=0.3) == ""  # deaf to '?'
    assert wire.ask("$X", timeout_s=0.3) == []
    wire.write(b"\x18")
    got = [t for _, t in wire.read_lines(lambda t: t == "[MSG:'$H'|'$X' to unlock]")]
    assert got == ["", BANNER, "[MSG:'$H'|'$X' to unlock]"]  # the unread $X is flushed
    assert fields(wire.status())["state"] == "Alarm"  # and the board stays locked


def check_feed_hold_and_resume(sim, wire):
    sim.time_scale = 1.0
    # A 0.5 s deceleration from 1 mm/s at $120 = 2 mm/s^2, long enough for a '?' round trip
    # on a loaded machine; the hold comes once the move cruises (0.5 s of acceleration).
    assert wire.ask("$120=2") == ["ok"]
    start_move(wire, "G1 X2 F60")
    time.sleep(0.6)
    wire.write(b"!")
    assert fields(wire.status())["state"] == "Hold:1"  # decelerating
    held = fields(wire.wait_state("Hold:0"))["MPos"]
    assert wire.ask("G4 P0", timeout_s=0.3) == []  # nothing is read while held
    assert fields(wire.status())["MPos"] == held
    sim.time_scale = 0.05
    wire.write(b"~")
    assert [t for _, t in wire.read_lines(lambda t: t == "ok", 5)][-1] == "ok"
    assert fields(wire.status())["MPos"] == "2.000,0.000,0.000"
    wire.write(b"!")  # a hold in Idle suspends too, until '~'
    assert fields(wire.status())["state"] == "Hold:0"
    wire.write(b"~")
    assert fields(wire.status())["state"] == "Idle"


def check_planner_back_pressure(sim, wire):
    sim.time_scale = 1.0
    assert wire.ask("$10=3") == ["ok"] and wire.ask("G21 G91 G94") == ["ok"]
    for k in range(15):
        assert wire.ask("G1 X0.5 F30", timeout_s=0.5) == ["ok"]  # 1 s each
    assert fields(wire.status())["Bf"] == "0,128"
    started = time.monotonic()
    assert wire.ask("G1 X0.5 F30", timeout_s=3) == ["ok"]  # waits for a free block
    assert time.monotonic() - started >= 0.5
    wire.write("G1 X0.5 F30\n" + "G21\n")
    time.sleep(0.02)
    assert fields(wire.status())["Bf"] == "0,124"  # the next line is parsed, 'G21\n' waits


def check_jog(sim, wire):
    assert wire.ask("$J=X1") == ["error:22"] and wire.ask("$J=G1X1F60") == ["error:16"]
    assert wire.ask("$J=G91 X5 F60") == ["ok"]
    report = fields(wire.wait_state("Jog"))
    assert wire.ask("G1 X1 F60") == ["error:9"] and wire.ask("$#") == ["error:8"]
    wire.write(b"\x85")  # jog cancel: decelerate, flush, Idle
    stopped = fields(wire.wait_state("Idle"))["MPos"]
    assert 0 < float(stopped.split(",")[0]) < 5 and report["state"] == "Jog"
    assert "G90" in wire.ask("$G")[0]  # the jog's G91 did not change the parser's mode
    start_move(wire, "G1 X20 F60")
    assert wire.ask("$J=X1F60") == ["error:8"]  # only from Idle or Jog


def check_eeprom_persists(sim, wire):
    assert wire.ask("$110=200") == ["ok"] and wire.ask("G10 L2 P1 X3") == ["ok"]
    for reset in ("ctrl-x", "power"):
        if reset == "ctrl-x":
            wire.write(b"\x18")
        else:
            sim.power_cycle()
        wire.read_lines(lambda t: t == BANNER)
        assert wire.ask("$#")[0] == "[G54:3.000,0.000,0.000]"
        assert "$110=200.000" in wire.ask("$$")


def check_timing_is_the_planners(sim, wire):
    """A G1 above $110 runs at $110: the host's per-axis formula at the asked feed is wrong,
    and the simulator, timing the planner's block, shows it."""
    sim.time_scale = 0.25
    assert wire.ask("$110=300") == ["ok"] and wire.ask("G21 G90 G94") == ["ok"]
    started = time.monotonic()
    assert wire.ask("G1 X10 F600") == ["ok"]
    cruise = set()
    while (report := fields(wire.status()))["state"] != "Idle":
        cruise.add(report["FS"])
    simulated_s = (time.monotonic() - started) / 0.25
    planner_s = axis_time_s(10, 300, PAPER[120])  # capped at $110
    wrong_s = axis_time_s(10, 600, PAPER[120])
    assert "300,0" in cruise and "600,0" not in cruise
    assert simulated_s == pytest.approx(planner_s, rel=0.05)
    assert abs(simulated_s - wrong_s) > 0.15 * wrong_s


BEHAVIOURS = [
    ("banner at power-up and after Ctrl-X",
     "report.c report_init_message; main.c main", check_banner),
    ("$$ lists $0..$132, uint8 or 3 decimals; $N=v checks",
     "report.c report_grbl_settings; settings.c settings_store_global_setting",
     check_settings_dump),
    ("$$ is error:8 during a cycle or hold",
     "system.c system_execute_line ('$$': STATE_CYCLE|STATE_HOLD)",
     check_settings_dump_blocked_in_a_cycle),
    ("? reports MPos or WPos as $10 bit 0 selects; Bf with bit 1",
     "report.c report_realtime_status (BITFLAG_RT_STATUS_POSITION_TYPE, BUFFER_STATE)",
     check_mpos_wpos_by_setting_10),
    ("WCO and Ov fields on their refresh counters",
     "report.c report_realtime_status; system.c system_flag_wco_change; config.h "
     "REPORT_WCO/OVR_REFRESH_*_COUNT; interface.md Real-time Status Reports",
     check_wco_and_ov_refresh),
    ("FS is the instantaneous feed",
     "report.c report_realtime_status (st_get_realtime_rate); stepper.c",
     check_instantaneous_feed),
    ("one ok or error:N per line; '\\r' and '\\n' end lines; 79 characters",
     "protocol.c protocol_main_loop; report.c report_status_message; interface.md "
     "Streaming Protocol: Simple Send-Response", check_ok_and_error_per_line),
    ("ALARM locks G-code (error:9), '$' still answers",
     "protocol.c protocol_main_loop (STATE_ALARM|STATE_JOG: STATUS_SYSTEM_GC_LOCK)",
     check_alarm_locks_gcode),
    ("$# answers only in Idle or Alarm (error:8)",
     "system.c system_execute_line (default case); report.c report_ngc_parameters",
     check_ngc_parameters_only_idle_or_alarm),
    ("$X unlocks an alarm with [MSG:Caution: Unlocked]",
     "system.c system_execute_line ('X'); report.c report_feedback_message",
     check_unlock),
    ("Ctrl-X in motion: ALARM:3 after $1 ms, ok for the interrupted line, banner 500 ms on",
     "motion_control.c mc_reset; stepper.c st_go_idle; report.c report_alarm_message; "
     "protocol.c protocol_exec_rt_system; main.c main", check_reset_in_motion),
    ("Ctrl-X when stopped (Hold:0): banner at once, no alarm, position kept",
     "motion_control.c mc_reset; main.c main (sys_position kept)", check_reset_when_stopped),
    ("ALARM:1: 500 ms, [MSG:Reset to continue], resets before it dropped, ? unanswered",
     "protocol.c protocol_exec_rt_system (critical event loop); report.c "
     "report_alarm_message; limits.c", check_alarm_1_window),
    ("! feed hold (Hold:1, Hold:0, lines not read), ~ resume",
     "protocol.c protocol_exec_rt_system (EXEC_FEED_HOLD, EXEC_CYCLE_START), "
     "protocol_exec_rt_suspend; interface.md Real-Time Control Commands",
     check_feed_hold_and_resume),
    ("planner back-pressure: 15 blocks, the next motion line's ok waits",
     "motion_control.c mc_line (plan_check_full_buffer); report.c (Bf); interface.md",
     check_planner_back_pressure),
    ("$J= jogs: state Jog, G-code error:9, jog cancel, errors 22/16/8, modes kept",
     "system.c system_execute_line ('J'); gcode.c gc_execute_line (GC_PARSER_JOG_MOTION); "
     "jog.c jog_execute; protocol.c (SUSPEND_JOG_CANCEL)", check_jog),
    ("$ settings and G54 persist across Ctrl-X and power cycles (EEPROM)",
     "settings.c settings_write_coord_data, settings_store_global_setting; gcode.c gc_init; "
     "interface.md EEPROM Issues", check_eeprom_persists),
    ("move timing is the planner's, not the host's estimate",
     "planner.c plan_buffer_line (limit_value_by_axis_maximum)", check_timing_is_the_planners),
]


@pytest.mark.parametrize("behaviour, grbl_reference, check", BEHAVIOURS,
                         ids=[b[0] for b in BEHAVIOURS])
def test_simulator_answers_as_grbl_1_1h(board, behaviour, grbl_reference, check):
    assert grbl_reference
    check(*board)


# -- the host against the firmware-like timing -----------------------------------------------

def records(log):
    return [json.loads(line) for line in Path(log).read_text().splitlines()]


def execute(plan_path, port, log, *extra):
    return main(["execute", str(plan_path), "--port", port, "--yes", "--log", str(log),
                 "--banner-timeout", "0.2", "--allow-unreached", "--robot",
                 str(REPO / "hardware" / "paper_guidewire_robot.yaml"), *extra])


def test_after_alarm_1_the_host_resets_once_grbl_takes_it(tmp_path, capsys):
    plan = synthetic_guidewire_plan().write(tmp_path / "plan.json")
    log = tmp_path / "run.jsonl"
    faults = SimulatorFaults(alarm_on_motion_line=5, alarm_code=1)
    with SimulatedGrblController(PAPER, time_scale=0.02, faults=faults) as sim:
        assert execute(plan, sim.port, log) == 2
        assert "ALARM:1" in capsys.readouterr().err
        assert not sim.awaiting_reset and sim.state == "Alarm"  # the reset was taken
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["wpos"] is not None
        assert stop["position_known"] is False
        board = PAPER_ROBOT.controllers[0].name
        assert stop["wpos"][board] == pytest.approx(list(sim.work_position()[:2]), abs=1e-3)
        texts = [(r["kind"], r["text"]) for r in records(log) if r["kind"] in ("rx", "rt")]
        after = texts[texts.index(("rx", "ALARM:1")):]
        resets = [k for k, t in enumerate(after) if t == ("rt", "0x18")]
        assert len(resets) == 1 and after.index(("rx", "[MSG:Reset to continue]")) < resets[0]


def test_a_reset_grbl_dropped_is_sent_once_more():
    faults = SimulatorFaults(alarm_on_motion_line=1, alarm_code=1)
    with SimulatedGrblController(PAPER, time_scale=0.05, faults=faults) as sim:
        events = []
        with GrblClient(sim.port, banner_timeout_s=0.2,
                        log=lambda d, t: events.append((d, t))) as client:
            with pytest.raises(GrblAlarm):
                client.send("G21 G90 G94")
                client.send("G1 X1 F60")
                client.send("G4 P0")
            assert client.soft_reset() == []  # the first 0x18 falls in the 500 ms window
            after = events[events.index(("rx", "ALARM:1")):]
            assert [t for d, t in after if d == "rt"].count("0x18") == 2
            assert any("resetting once more" in t for d, t in events if d == "event")
            assert client.status().state == "Alarm" and not sim.awaiting_reset


def moving_board(time_scale=0.2):
    """A board still moving after its host died: a client started a 20 mm move and left."""
    sim = SimulatedGrblController(PAPER, time_scale=time_scale).start()
    with GrblClient(sim.port, banner_timeout_s=0.2) as first:
        first.send("G21 G90 G94")
        first.send("G1 X20 F60")
    assert sim.is_moving()
    return sim


def test_connect_reset_of_a_moving_board_is_reported_not_hidden():
    with moving_board() as sim:
        client = GrblClient(sim.port, banner_timeout_s=0.3)  # the simulator's default wait
        assert client.connect() == BANNER  # not "no GRBL banner"
        assert client.connect_alarms == [3] and client.status().state == "Alarm"
        client.close()
        assert not sim.is_moving()


def test_execute_refuses_a_board_that_was_moving_and_does_not_unlock_it(tmp_path, capsys):
    plan = synthetic_guidewire_plan().write(tmp_path / "plan.json")
    log = tmp_path / "run.jsonl"
    with moving_board() as sim:
        before = len(sim.lines_received)
        assert execute(plan, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "was moving when its port opened" in err and "no longer trusted" in err
        assert "ALARM:3" in err and "no GRBL banner" not in err
        assert "$X" not in sim.lines_received and sim.state == "Alarm"
        assert not any(line.startswith("G") for line in sim.lines_received[before:])
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"] is False
        sim.hand_move_to(0.0, 0.0)  # the operator puts the robot back at V(0)
        sim.time_scale = 0.02
        assert execute(plan, sim.port, log, "--resume", str(log), "--rezeroed") == 0
        out = capsys.readouterr().out
        assert "Board 'wire' is locked (Alarm); confirming unlocks it ($X)." in out
        assert records(log)[-1]["kind"] == "complete"
