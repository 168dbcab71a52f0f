"""The GRBL 1.1 client against the SimulatedGrblController on a pty: the line protocol,
realtime commands, typed errors and alarms with GRBL's meanings."""

import time

import pytest

from drake_cath.actuation.grbl_client import GrblClient, parse_status
from drake_cath.actuation.grbl_codes import (ALARM_MEANINGS, ERROR_MEANINGS, GrblAlarm,
                                             GrblError, GrblNoBanner)
from drake_cath.actuation.grbl_settings import read_settings_file
from drake_cath.actuation.simulator import BANNER, SimulatedGrblController, SimulatorFaults
from drake_cath.core.errors import ActuationError


@pytest.fixture
def client():
    settings = read_settings_file("hardware/paper_guidewire_robot.grbl.txt")
    with SimulatedGrblController(settings, time_scale=0.05) as sim:
        with GrblClient(sim.port, banner_timeout_s=0.2) as c:
            yield c, sim


def test_code_tables_are_grbl_1_1s():
    # GRBL 1.1 defines errors 1-17 and 20-38 and alarms 1-10 (doc/csv in gnea/grbl).
    assert set(ERROR_MEANINGS) == set(range(1, 18)) | set(range(20, 39))
    assert set(ALARM_MEANINGS) == set(range(1, 11))
    e = GrblError(22, "G1 X1")
    assert isinstance(e, ActuationError) and e.code == 22
    assert "error:22: the feed rate has not yet been set or is undefined" in str(e)
    assert GrblAlarm(2).position_retained and not GrblAlarm(3).position_retained
    assert "reset while in motion" in str(GrblAlarm(3)) and "--rezeroed" in str(GrblAlarm(3))


def test_status_report_parsing():
    s = parse_status("<Hold:0|MPos:1.000,-2.500,3.000|FS:0,0|WCO:0.000,1.551,5.664>")
    assert (s.state, s.substate, s.mpos, s.wco) == ("Hold", 0, (1.0, -2.5, 3.0),
                                                    (0.0, 1.551, 5.664))
    assert s.is_stopped and not parse_status("<Hold:1|MPos:0,0,0|FS:5,0>").is_stopped
    with pytest.raises(ActuationError, match=r"\$10=1"):
        parse_status("<Idle|WPos:0.000,0.000,0.000|FS:0,0>")


def test_banner_settings_and_errors(client):
    c, sim = client
    assert c.banner == BANNER
    settings = c.read_settings()
    assert settings[100] == 3200 and settings[101] == 1.333  # GRBL prints 3 decimals
    with pytest.raises(GrblError, match="error:22"):  # G93 needs F on every G1
        c.send("G93")
        c.send("G1 X1")
    with pytest.raises(GrblError, match="error:20"):
        c.send("G2 X1 Y1 I1")
    assert c.status().state == "Idle" and sim.machine_position() == (0.0, 0.0, 0.0)


def test_g4_p0_answers_once_motion_finished(client):
    c, sim = client
    for line in ("G21", "G90", "G94", "G1 X2 Y30 F120"):
        c.send(line)
    assert c.status().state == "Run"  # `ok` for G1 means queued, not done
    c.send("G4 P0", timeout_s=10)
    status = c.status()
    assert status.state == "Idle" and status.mpos[:2] == (2.0, 30.0)


def test_feed_hold_resume_and_reset_keep_position(client):
    c, sim = client
    sim.time_scale = 0.2
    c.send("G94")
    c.send("G1 X5 F60")  # 5 s of motion, 1 s at this time scale
    time.sleep(0.05)
    c.feed_hold()
    deadline = time.monotonic() + 5
    while not (s := c.status()).is_stopped and time.monotonic() < deadline:
        pass
    assert (s.state, s.substate) == ("Hold", 0)
    held = s.mpos[0]
    assert 0 < held < 5 and c.status().mpos[0] == held
    c.resume()
    c.send("G4 P0", timeout_s=10)
    assert c.status().mpos[0] == 5.0
    c.send("G1 X0 F60")
    time.sleep(0.05)
    c.feed_hold()
    while not c.status().is_stopped:
        pass
    stopped = c.status().mpos[0]
    assert c.soft_reset() == []  # a reset in Hold:0 keeps the position: no ALARM:3
    assert c.status().state == "Idle" and c.status().mpos[0] == stopped


def test_reset_while_moving_raises_alarm_3_and_locks(client):
    c, sim = client
    sim.time_scale = 0.2
    c.send("G94")
    c.send("G1 X5 F60")
    time.sleep(0.05)
    assert c.soft_reset() == [3]
    assert c.status().state == "Alarm"
    with pytest.raises(GrblError, match="error:9"):
        c.send("G1 X1 F60")
    c.unlock()
    assert c.status().state == "Idle"


def test_alarm_during_a_move_is_typed(client):
    c, sim = client
    sim.faults.alarm_on_motion_line, sim.faults.alarm_code = 1, 1
    c.send("G94")
    with pytest.raises(GrblAlarm) as info:
        c.send("G1 X5 F60")
        c.send("G4 P0", timeout_s=10)
    assert info.value.code == 1 and not info.value.position_retained
    assert "hard limit triggered" in str(info.value)
    assert not sim.is_moving() and sim.state == "Alarm"


def test_character_counting_keeps_the_rx_buffer(client):
    c, sim = client
    lines = ["G21", "G90", "G93"] + [f"G1 X{0.25 * k:.2f} Y{0.75 * k:.2f} F600"
                                     for k in range(1, 40)] + ["G4 P0"]
    events = []
    c._log = lambda direction, text: events.append(direction)
    c.stream(lines, character_counting=True, timeout_s=20)
    assert "tx,tx,tx" in ",".join(events)  # several lines in flight, unlike send-response
    assert sim.machine_steps()[:2] == (round(0.25 * 39 * 3200), 39)
    assert sim.lines_received[-len(lines):] == lines


def test_no_banner_is_typed():
    with SimulatedGrblController(faults=SimulatorFaults(silent=True)) as sim:
        with pytest.raises(GrblNoBanner, match="nothing was sent"):
            GrblClient(sim.port, banner_timeout_s=0.1).connect()
        assert sim.lines_received == []


def test_any_pyserial_url_and_a_missing_port():
    # loop:// echoes what is sent: a port that is open but never says the GRBL banner.
    with pytest.raises(GrblNoBanner):
        GrblClient("loop://", banner_timeout_s=0.05).connect()
    with pytest.raises(ActuationError, match="cannot open /dev/ttyDOES_NOT_EXIST"):
        GrblClient("/dev/ttyDOES_NOT_EXIST").connect()
