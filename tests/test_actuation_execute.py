"""`drake-cath execute` end to end against the SimulatedGrblController on a real pty, and every
fault the robot must survive: each ends with the robot stopped, a clear message, the log
intact and `--resume` finishing the plan."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.mechanism import load_mechanism
from drake_cath.actuation.simulator import SimulatedGrblController, SimulatorFaults
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan
from drake_cath.cli import main

REPO = Path(__file__).resolve().parents[1]
FAST = 0.02  # simulator wall seconds per simulated second


@pytest.fixture(scope="module")
def mechanism():
    return load_mechanism(REPO / "hardware" / "paper_actuator.yaml")


@pytest.fixture
def plan_path(tmp_path):
    return synthetic_guidewire_plan().write(tmp_path / "synthetic_plan.json")


def configured_simulator(mechanism, time_scale=FAST, **faults):
    return SimulatedGrblController(mechanism.grbl_settings(), time_scale=time_scale,
                                   faults=SimulatorFaults(**faults)).start()


def execute(plan_path, port, log, *extra):
    return main(["execute", str(plan_path), "--port", port, "--yes", "--log", str(log),
                 "--banner-timeout", "0.2", *extra])


def records(log):
    lines = Path(log).read_text().splitlines()
    return [json.loads(line) for line in lines]  # raises if any record is damaged


def final_target(mechanism, plan_path):
    from drake_cath.core.plan_file import read_plan
    program = build_program(read_plan(plan_path), mechanism)
    return program.target(program.num_steps), program


def assert_finished(sim, mechanism, plan_path, log, capsys=None):
    (x, y), program = final_target(mechanism, plan_path)
    wx, wy, _ = sim.work_position()
    assert (wx, wy) == pytest.approx((x, y), abs=1e-6)  # $101 = 1.3333333, not 4/3
    assert not sim.is_moving() and sim.state == "Idle"
    kinds = [r["kind"] for r in records(log)]
    assert kinds[-1] == "complete"
    done = [r["step"] for r in records(log) if r["kind"] == "step_done"]
    assert done[-1] == program.num_steps


def test_end_to_end_on_the_simulator(mechanism, plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism) as sim:
        assert execute(plan_path, sim.port, log) == 0
        _, program = final_target(mechanism, plan_path)
        last = program.moves[-1]
        assert sim.machine_steps()[:2] == (last.x_steps, last.y_steps)  # exact microsteps
        assert_finished(sim, mechanism, plan_path, log)
        motion = [line for line in sim.lines_received if line.startswith("G1 ")]
        assert motion == [m.motion_line for m in program.moves if m.motion_line]
    recs = records(log)
    serial = [r for r in recs if r["kind"] in ("tx", "rx")
              and not (r["kind"] == "rx" and not (r["text"] == "ok" or
                                                  r["text"].startswith("error")))]
    sent = [r for r in serial if r["kind"] == "tx"]
    # Send-response: every line sent is followed by its own ok before the next line goes out.
    for a, b in zip(serial[0::2], serial[1::2]):
        assert a["kind"] == "tx" and b["kind"] == "rx" and b["text"] == "ok"
    assert len(serial) == 2 * len(sent)
    steps_of_motion = {r["step"] for r in sent if r["text"].startswith(("G1 ", "G4 "))}
    assert steps_of_motion == set(range(1, program.num_steps + 1))
    assert all(r["t"] > 0 and r["iso"].endswith("+00:00") for r in recs)


def test_character_counting_streams_the_same_program(mechanism, plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism) as sim:
        assert execute(plan_path, sim.port, log, "--character-counting") == 0
        assert_finished(sim, mechanism, plan_path, log)


def test_no_banner_then_resume(mechanism, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, silent=True) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "no GRBL banner" in err and "nothing was sent to the robot" in err
        assert sim.lines_received == [] and sim.machine_position() == (0.0, 0.0, 0.0)
        assert records(log)[-1]["kind"] == "connect_failed"
        sim.faults.silent = False  # the operator fixes the cable / the baud rate
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, mechanism, plan_path, log)


def test_error_mid_plan_stops_and_resumes(mechanism, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, error_on_motion_line=4, error_code=33) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "error:33: the motion command target is invalid" in err
        assert "The robot is stopped. Last acknowledged step 3 of 11" in err
        _, program = final_target(mechanism, plan_path)
        assert sim.work_position()[:2] == pytest.approx(program.target(3), abs=1e-6)
        assert not sim.is_moving() and sim.state == "Idle"
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"] and stop["step"] == 4
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, mechanism, plan_path, log)
        starts = [r["step"] for r in records(log) if r["kind"] == "step_start"]
        assert starts == [1, 2, 3, 4] + list(range(4, 12))  # resumed at the failed step


def test_alarm_requires_rezero_then_resumes(mechanism, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, alarm_on_motion_line=5, alarm_code=1) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "ALARM:1" in err and "hard limit triggered" in err
        assert "--rezeroed" in err and "Last acknowledged step 4" in err
        assert not sim.is_moving() and sim.state == "Alarm"
        assert records(log)[-1]["position_known"] is False
        sim.faults.silent = True  # a failed reconnect must not make the position known again
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        sim.faults.silent = False
        # Without re-zeroing the tool refuses to move.
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        assert "position was lost" in capsys.readouterr().err
        sim.hand_move_to(0.0, 0.0)  # the operator puts the robot back at V(0)
        assert execute(plan_path, sim.port, log, "--resume", str(log), "--rezeroed") == 0
        assert_finished(sim, mechanism, plan_path, log)


def test_port_vanishing_mid_plan(mechanism, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, close_on_motion_line=6) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "vanished" in err and "during plan step 6" in err and "--rezeroed" in err
        assert not sim.is_open and not sim.is_moving()
    assert records(log)[-1]["kind"] == "stop"
    # A power-cycled controller on a new port; the operator re-zeroed the robot at V(0).
    with configured_simulator(mechanism) as sim:
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        assert "--rezeroed" in capsys.readouterr().err
        assert execute(plan_path, sim.port, log, "--resume", str(log), "--rezeroed") == 0
        assert_finished(sim, mechanism, plan_path, log)


def test_ctrl_c_feed_holds_then_resets(mechanism, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, time_scale=0.4) as sim:
        proc = subprocess.Popen(
            [sys.executable, "-m", "drake_cath.cli", "execute", str(plan_path), "--port",
             sim.port, "--yes", "--log", str(log), "--banner-timeout", "0.2"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if log.exists() and any(r["kind"] == "step_start" and r["step"] == 4
                                    for r in records(log)[:-1]):
                break
            time.sleep(0.05)
        time.sleep(0.2)  # into the move of step 4
        proc.send_signal(signal.SIGINT)
        time.sleep(0.03)
        proc.send_signal(signal.SIGINT)  # an impatient second press must not cut the stop short
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
        assert "Ctrl-C: feed hold, then soft reset during plan step 4. The robot is stopped." in err
        assert "Last acknowledged step 3 of 11" in err and "--resume" in err
        rt = [r["text"] for r in records(log) if r["kind"] == "rt" and r["text"] != "?"]
        assert rt[-2:] == ["!", "0x18"]
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"] and stop["alarms"] == []
        position = sim.machine_position()
        time.sleep(0.3)
        assert sim.machine_position() == position and sim.state == "Idle"
        _, program = final_target(mechanism, plan_path)
        x3, x4 = program.target(3)[0], program.target(4)[0]
        assert x3 <= position[0] <= x4  # stopped on the way from step 3 to step 4
        sim.time_scale = FAST
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, mechanism, plan_path, log)


def test_plan_beyond_travel_is_refused_before_any_motion(mechanism, tmp_path, capsys):
    sequence = [(10 + 8 * k, 0.0) for k in range(12)]
    path = synthetic_guidewire_plan(sequence).write(tmp_path / "too_far.json")
    with configured_simulator(mechanism) as sim:
        assert execute(path, sim.port, tmp_path / "run.jsonl") == 2
        assert "outside its 0..100 mm travel; refused before any motion" in capsys.readouterr().err
        assert sim.lines_received == [] and sim.machine_position() == (0.0, 0.0, 0.0)


def test_settings_mismatch_is_reported_and_applied(mechanism, plan_path, tmp_path, capsys):
    with SimulatedGrblController(time_scale=FAST).start() as sim:  # stock GRBL 1.1h settings
        args = ["execute", "--port", sim.port, "--banner-timeout", "0.2", "--log",
                str(tmp_path / "settings.jsonl")]
        assert main(args + ["--check-settings"]) == 1
        out = capsys.readouterr().out
        assert "$100: controller 250.0, file 3200" in out
        assert "$101: controller 250.0, file 1.3333333" in out
        assert "$1: controller 25.0, file 255" in out
        assert execute(plan_path, sim.port, tmp_path / "run.jsonl") == 2
        assert "settings differ" in capsys.readouterr().err
        assert not any(line.startswith("G") for line in sim.lines_received)
        assert main(args + ["--apply-settings", "--yes"]) == 0
        assert sim.settings[101] == 1.3333333 and sim.settings[100] == 3200
        assert main(args + ["--check-settings"]) == 0


def test_resume_on_a_board_that_reset_restores_the_logged_position(mechanism, plan_path,
                                                                   tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(mechanism, error_on_motion_line=7) as sim:
        assert execute(plan_path, sim.port, log) == 2
    (x, y), program = final_target(mechanism, plan_path)
    logged = program.moves[5]  # step 6 was the last one finished
    # Opening the port of an Uno resets it: its step counters restart at 0 where it stands.
    with configured_simulator(mechanism) as sim:
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        out = capsys.readouterr().out
        assert "the log's last position is X=11.2500 mm, Y=45.00 deg" in out
        assert any(r["kind"] == "position_set" for r in records(log))
        moved = sim.machine_steps()[:2]
        last = program.moves[-1]
        assert moved == (last.x_steps - logged.x_steps, last.y_steps - logged.y_steps)
        assert_finished(sim, mechanism, plan_path, log)


def test_no_terminal_and_no_yes_refuses_before_connecting(mechanism, plan_path, tmp_path,
                                                          capsys):
    with configured_simulator(mechanism) as sim:
        assert main(["execute", str(plan_path), "--port", sim.port, "--log",
                     str(tmp_path / "run.jsonl")]) == 2
        assert "no terminal to confirm on" in capsys.readouterr().err
        assert sim.lines_received == [] and not (tmp_path / "run.jsonl").exists()
