"""`drake-cath execute` end to end against SimulatedGrblControllers on real ptys, and every
fault the robot must survive, on the paper's one-board robot and on the four-axis robot of two
boards: each ends with every board stopped, a one-line message, the log intact and `--resume`
finishing the plan."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_settings import controller_settings, load_checked_robot
from drake_cath.actuation.simulator import SimulatedGrblController, SimulatorFaults
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan, two_tool_plan
from drake_cath.cli import main
from drake_cath.core.plan_file import read_plan

REPO = Path(__file__).resolve().parents[1]
FAST = 0.02  # simulator wall seconds per simulated second
PAPER = REPO / "hardware" / "paper_guidewire_robot.yaml"
FOUR_AXIS = REPO / "hardware" / "four_axis_robot.yaml"


@pytest.fixture(scope="module")
def robot():
    return load_checked_robot(PAPER)


@pytest.fixture(scope="module")
def four_axis():
    return load_checked_robot(FOUR_AXIS)


@pytest.fixture
def plan_path(tmp_path):
    return synthetic_guidewire_plan().write(tmp_path / "synthetic_plan.json")


@pytest.fixture
def two_tool_plan_path(tmp_path):
    return two_tool_plan().write(tmp_path / "two_tool_plan.json")


def configured_simulator(robot, time_scale=FAST, board=None, **faults):
    controller = robot.controllers[0] if board is None else \
        next(c for c in robot.controllers if c.name == board)
    return SimulatedGrblController(controller_settings(robot, controller),
                                   time_scale=time_scale,
                                   faults=SimulatorFaults(**faults)).start()


def execute(plan_path, port, log, *extra, robot=PAPER):
    ports = ["--port", port] if isinstance(port, str) else \
        [a for name, p in port.items() for a in ("--port", f"{name}={p}")]
    return main(["execute", str(plan_path), *ports, "--yes", "--log", str(log),
                 "--banner-timeout", "0.2", "--allow-unreached", "--robot", str(robot),
                 *extra])


def records(log):
    lines = Path(log).read_text().splitlines()
    return [json.loads(line) for line in lines]  # raises if any record is damaged


def program_of(robot, plan_path):
    return build_program(read_plan(plan_path), robot)


def assert_finished(sims, robot, plan_path, log):
    """Every board at the program's final target, in whole microsteps, Idle; the log ends."""
    sims = sims if isinstance(sims, dict) else {robot.controllers[0].name: sims}
    program = program_of(robot, plan_path)
    final = program.moves[-1]
    for c in robot.controllers:
        sim = sims[c.name]
        n = len(c.axes)
        # Within one microstep ($101 = 1.3333333 on the board, not 4/3; a resume after a reset
        # restores the logged 3-decimal position)
        for axis, here, planned in zip(c.axes, sim.work_position()[:n],
                                       final.board(c.name).position):
            assert abs(here - planned) <= axis.resolution
        assert not sim.is_moving() and sim.state == "Idle"
    kinds = [r["kind"] for r in records(log)]
    assert kinds[-1] == "complete"
    done = [r["move"] for r in records(log) if r["kind"] == "step_done"]
    assert done[-1] == program.num_moves


def test_end_to_end_on_the_simulator(robot, plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot) as sim:
        assert execute(plan_path, sim.port, log) == 0
        program = program_of(robot, plan_path)
        last = program.moves[-1]
        assert sim.machine_steps()[:2] == last.boards[0].steps  # exact microsteps
        assert_finished(sim, robot, plan_path, log)
        motion = [line for line in sim.lines_received if line.startswith("G1 ")]
        assert motion == [m.boards[0].motion_line for m in program.moves
                          if m.boards[0].motion_line]
    recs = records(log)
    serial = [r for r in recs if r["kind"] in ("tx", "rx")
              and not (r["kind"] == "rx" and not (r["text"] == "ok" or
                                                  r["text"].startswith("error")))]
    sent = [r for r in serial if r["kind"] == "tx"]
    # Send-response: every line sent is followed by its own ok before the next line goes out.
    for a, b in zip(serial[0::2], serial[1::2]):
        assert a["kind"] == "tx" and b["kind"] == "rx" and b["text"] == "ok"
    assert len(serial) == 2 * len(sent)
    assert all(r["board"] == "wire" for r in sent)
    steps_of_motion = {r["step"] for r in sent if r["text"].startswith(("G1 ", "G4 "))}
    assert steps_of_motion == set(range(1, program.num_steps + 1))
    assert all(r["t"] > 0 and r["iso"].endswith("+00:00") for r in recs)


def test_character_counting_streams_the_same_program(robot, plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot) as sim:
        assert execute(plan_path, sim.port, log, "--character-counting") == 0
        assert_finished(sim, robot, plan_path, log)


def test_unreached_plan_is_refused_unless_allowed(robot, plan_path, tmp_path, capsys):
    assert main(["execute", str(plan_path), "--simulator", "--yes", "--robot", str(PAPER),
                 "--log", str(tmp_path / "run.jsonl")]) == 2
    err = capsys.readouterr().err
    assert "did not reach its goal (result.reached is false" in err
    assert "--allow-unreached" in err and not (tmp_path / "run.jsonl").exists()


def test_a_plan_snopt_did_not_reproduce_is_refused_unless_allowed(tmp_path, capsys):
    plan = synthetic_guidewire_plan()
    plan.result["reached"] = True
    plan.extra["verification"] = {"solver": "snopt", "agreed": False, "verified": False}
    path = plan.write(tmp_path / "plan.json")
    log = tmp_path / "run.jsonl"
    assert main(["execute", str(path), "--simulator", "--yes", "--robot", str(PAPER),
                 "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "verification failed (verification.verified is false)" in err
    assert "--allow-unverified" in err and not log.exists()
    plan.extra["verification"]["verified"] = True  # the check reads the plan, nothing else
    plan.write(path)
    with configured_simulator(load_checked_robot(PAPER)) as sim:
        assert main(["execute", str(path), "--port", sim.port, "--yes", "--robot", str(PAPER),
                     "--log", str(log), "--banner-timeout", "0.2"]) == 0


def test_a_plan_for_another_robot_is_refused_naming_the_fix(four_axis, tmp_path, capsys):
    plan = two_tool_plan()
    plan.extra["robot"] = four_axis.record()
    path = plan.write(tmp_path / "plan.json")
    assert main(["execute", str(path), "--dry-run", "--robot", str(PAPER)]) == 2
    err = capsys.readouterr().err
    assert "was planned for the robot 'four_axis_robot'" in err
    assert f"set `robot: {PAPER}` in the scenario" in err
    assert f"drake-cath plan --scenario SCENARIO --robot {PAPER}" in err
    # Without --robot, execute takes the robot the plan records.
    assert main(["execute", str(path), "--dry-run"]) == 0
    assert "robot four_axis_robot: 2 board(s)" in capsys.readouterr().out


def test_logs_go_beside_the_plan_or_to_the_user_data_folder(tmp_path, monkeypatch):
    from drake_cath.actuation.cli import default_log
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    assert default_log(tmp_path / "a" / "plan.json").parent == tmp_path / "a"
    assert default_log(None).parent == tmp_path / "data" / "drake_cath" / "logs"


def test_no_banner_then_resume(robot, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot, silent=True) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "no GRBL banner" in err and "nothing was sent to the robot" in err
        assert sim.lines_received == [] and sim.machine_position() == (0.0, 0.0, 0.0)
        assert records(log)[-1]["kind"] == "connect_failed"
        sim.faults.silent = False  # the operator fixes the cable / the baud rate
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, robot, plan_path, log)


def test_error_mid_plan_stops_and_resumes(robot, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot, error_on_motion_line=4, error_code=33) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        assert "error:33: the motion command target is invalid" in err
        program = program_of(robot, plan_path)
        failed = program.moves[3]
        assert f"{failed.label}, board 'wire': GRBL rejected" in err
        assert f"Last finished: {program.moves[2].label} of 11" in err
        assert sim.work_position()[:2] == pytest.approx(program.target(3)["wire"], abs=1e-6)
        assert not sim.is_moving() and sim.state == "Idle"
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"] and stop["step"] == failed.step
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, robot, plan_path, log)
        starts = [r["move"] for r in records(log) if r["kind"] == "step_start"]
        assert starts == [1, 2, 3, 4] + list(range(4, program.num_moves + 1))


def test_alarm_requires_rezero_then_resumes(robot, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot, alarm_on_motion_line=5, alarm_code=1) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        program = program_of(robot, plan_path)
        assert "ALARM:1" in err and "hard limit triggered" in err
        assert f"{program.moves[4].label}, board 'wire': GRBL ALARM:1" in err
        assert "--rezeroed" in err and f"Last finished: {program.moves[3].label}" in err
        assert not sim.is_moving()
        assert records(log)[-1]["position_known"] is False
        sim.faults.silent = True  # a failed reconnect must not make the position known again
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        sim.faults.silent = False
        # Without re-zeroing the tool refuses to move.
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        assert "position was lost" in capsys.readouterr().err
        sim.hand_move_to(0.0, 0.0)  # the operator puts the robot back at V(0)
        assert execute(plan_path, sim.port, log, "--resume", str(log), "--rezeroed") == 0
        assert_finished(sim, robot, plan_path, log)


def test_port_vanishing_mid_plan(robot, plan_path, tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot, close_on_motion_line=6) as sim:
        assert execute(plan_path, sim.port, log) == 2
        err = capsys.readouterr().err
        label = program_of(robot, plan_path).moves[5].label
        assert "vanished" in err and f"{label}, board 'wire': " in err and "--rezeroed" in err
        assert not sim.is_open and not sim.is_moving()
    assert records(log)[-1]["kind"] == "stop"
    # A power-cycled controller on a new port; the operator re-zeroed the robot at V(0).
    with configured_simulator(robot) as sim:
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 2
        assert "--rezeroed" in capsys.readouterr().err
        assert execute(plan_path, sim.port, log, "--resume", str(log), "--rezeroed") == 0
        assert_finished(sim, robot, plan_path, log)


def _interrupt(cmd, log, move, sims):
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.exists() and any(r["kind"] == "step_start" and r["move"] == move
                                for r in records(log)[:-1]):
            break
        time.sleep(0.05)
    time.sleep(0.2)  # into the move
    proc.send_signal(signal.SIGINT)
    time.sleep(0.03)
    proc.send_signal(signal.SIGINT)  # an impatient second press must not cut the stop short
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


def test_ctrl_c_feed_holds_then_resets(robot, plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    program = program_of(robot, plan_path)
    with configured_simulator(robot, time_scale=0.4) as sim:
        code, err = _interrupt(
            [sys.executable, "-m", "drake_cath.cli", "execute", str(plan_path), "--port",
             sim.port, "--yes", "--log", str(log), "--banner-timeout", "0.2",
             "--allow-unreached", "--robot", str(PAPER)], log, 4, [sim])
        assert code == 130, err
        assert (f"{program.moves[3].label}: Ctrl-C: feed hold, then soft reset. Every "
                "board is stopped.") in err
        assert f"Last finished: {program.moves[2].label} of 11" in err and "--resume" in err
        rt = [r["text"] for r in records(log) if r["kind"] == "rt" and r["text"] != "?"]
        assert rt[-2:] == ["!", "0x18"]
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"]
        position = sim.machine_position()
        time.sleep(0.3)
        assert sim.machine_position() == position and sim.state == "Idle"
        x3, x4 = program.target(3)["wire"][0], program.target(4)["wire"][0]
        assert min(x3, x4) - 1e-3 <= position[0] <= max(x3, x4) + 1e-3  # on the way 3 -> 4
        sim.time_scale = FAST
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        assert_finished(sim, robot, plan_path, log)


def test_plan_beyond_travel_is_refused_before_any_motion(robot, tmp_path, capsys):
    sequence = [(10 + 8 * k, 0.0) for k in range(12)]
    path = synthetic_guidewire_plan(sequence).write(tmp_path / "too_far.json")
    with configured_simulator(robot) as sim:
        assert execute(path, sim.port, tmp_path / "run.jsonl") == 2
        assert "outside its 0..100 mm travel; refused before any motion" in capsys.readouterr().err
        assert sim.lines_received == [] and sim.machine_position() == (0.0, 0.0, 0.0)


def test_settings_mismatch_is_reported_and_applied(robot, plan_path, tmp_path, capsys):
    with SimulatedGrblController(time_scale=FAST).start() as sim:  # stock GRBL 1.1h settings
        args = ["execute", "--port", sim.port, "--banner-timeout", "0.2", "--robot", str(PAPER),
                "--log", str(tmp_path / "settings.jsonl")]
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


def test_resume_on_a_board_that_reset_restores_the_logged_position(robot, plan_path,
                                                                   tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with configured_simulator(robot, error_on_motion_line=7) as sim:
        assert execute(plan_path, sim.port, log) == 2
    program = program_of(robot, plan_path)
    logged = program.moves[5].boards[0]  # sub-step 6 was the last one finished
    x, y = logged.position
    # Opening the port of an Uno resets it: its step counters restart at 0 where it stands.
    with configured_simulator(robot) as sim:
        assert execute(plan_path, sim.port, log, "--resume", str(log)) == 0
        out = capsys.readouterr().out
        assert f"the log's last position is [wire] {x:.4f} {y:.4f}" in out
        assert any(r["kind"] == "position_set" for r in records(log))
        moved = sim.machine_steps()[:2]
        last = program.moves[-1].boards[0]
        assert moved == tuple(a - b for a, b in zip(last.steps, logged.steps))
        assert_finished(sim, robot, plan_path, log)


def test_no_terminal_and_no_yes_refuses_before_connecting(robot, plan_path, tmp_path, capsys):
    with configured_simulator(robot) as sim:
        assert main(["execute", str(plan_path), "--port", sim.port, "--log",
                     str(tmp_path / "run.jsonl"), "--allow-unreached"]) == 2
        assert "no terminal to confirm on" in capsys.readouterr().err
        assert sim.lines_received == [] and not (tmp_path / "run.jsonl").exists()


# -- two boards -------------------------------------------------------------------------------

def two_boards(four_axis, time_scale=FAST, **faults_by_board):
    return {c.name: configured_simulator(four_axis, time_scale, board=c.name,
                                         **faults_by_board.get(c.name, {}))
            for c in four_axis.controllers}


def close_all(sims):
    for sim in sims.values():
        sim.close()


def ports(sims):
    return {name: sim.port for name, sim in sims.items()}


def assert_every_board_stopped(sims, log, err):
    for sim in sims.values():
        if sim.is_open:
            assert not sim.is_moving() and sim.state in ("Idle", "Alarm")
    messages = [line for line in err.splitlines() if line.startswith("drake-cath execute:")]
    assert len(messages) == 1 and "Every board is stopped." in messages[0], err  # one line
    recs = records(log)  # every record intact
    assert recs[-1]["kind"] == "stop" and set(recs[-1]["wpos"]) == set(sims)


def test_two_boards_run_the_statics_sub_steps_in_order(four_axis, two_tool_plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    sims = two_boards(four_axis)
    try:
        assert execute(two_tool_plan_path, ports(sims), log, robot=FOUR_AXIS) == 0
        assert_finished(sims, four_axis, two_tool_plan_path, log)
    finally:
        close_all(sims)
    program = program_of(four_axis, two_tool_plan_path)
    recs = records(log)
    # The logged moves are the statics' sub-steps, in order, each done on every board before
    # the next one's first line goes out.
    done = [(r["step"], r["substep"]) for r in recs if r["kind"] == "step_done"]
    assert done == [(m.step, m.substep) for m in program.moves]
    current = None
    for r in recs:
        if r["kind"] == "step_start":
            current, pending = r["move"], set()
        elif r["kind"] == "tx" and r["text"].startswith("G1 "):
            move = program.moves[current - 1]
            assert r["text"] == move.board(r["board"]).motion_line
            pending.add(r["board"])
        elif r["kind"] == "step_done":
            move = program.moves[current - 1]
            assert pending == {b.controller for b in move.boards if b.lines}
    both = [m for m in program.moves if all(b.lines for b in m.boards)]
    assert len(both) >= 3  # interleaved: sub-steps that move both boards together


def _fault_then_resume(four_axis, plan_path, tmp_path, capsys, *, faults, expect, rezero):
    log = tmp_path / "run.jsonl"
    sims = two_boards(four_axis, **faults)
    try:
        assert execute(plan_path, ports(sims), log, robot=FOUR_AXIS) == 2
        err = capsys.readouterr().err
        for text in expect:
            assert text in err, err
        assert "Every board is stopped." in err
        assert_every_board_stopped(sims, log, err)
        known = records(log)[-1]["position_known"]
        assert known is (not rezero)
        close_all(sims)
        sims = two_boards(four_axis)  # reconnected, power-cycled boards
        extra = ("--rezeroed",) if rezero else ()
        assert execute(plan_path, ports(sims), log, "--resume", str(log), *extra,
                       robot=FOUR_AXIS) == 0
        assert_finished(sims, four_axis, plan_path, log)
    finally:
        close_all(sims)


def test_two_boards_one_alarm_stops_both(four_axis, two_tool_plan_path, tmp_path, capsys):
    program = program_of(four_axis, two_tool_plan_path)
    _fault_then_resume(four_axis, two_tool_plan_path, tmp_path, capsys,
                       faults={"catheter": {"alarm_on_motion_line": 3, "alarm_code": 1}},
                       expect=["board 'catheter': GRBL ALARM:1", "plan step"],
                       rezero=True)
    assert program.num_moves > 3


def test_two_boards_one_port_vanishing_stops_both(four_axis, two_tool_plan_path, tmp_path,
                                                  capsys):
    _fault_then_resume(four_axis, two_tool_plan_path, tmp_path, capsys,
                       faults={"wire": {"close_on_motion_line": 4}},
                       expect=["board 'wire': ", "vanished", "plan step",
                               "[wire] unknown"], rezero=True)


def test_two_boards_one_error_stops_both(four_axis, two_tool_plan_path, tmp_path, capsys):
    _fault_then_resume(four_axis, two_tool_plan_path, tmp_path, capsys,
                       faults={"catheter": {"error_on_motion_line": 2, "error_code": 33}},
                       expect=["board 'catheter': GRBL rejected", "error:33",
                               "plan step"], rezero=False)


def test_two_boards_ctrl_c_stops_both(four_axis, two_tool_plan_path, tmp_path):
    log = tmp_path / "run.jsonl"
    sims = two_boards(four_axis, time_scale=0.4)
    try:
        cmd = [sys.executable, "-m", "drake_cath.cli", "execute", str(two_tool_plan_path),
               "--yes", "--log", str(log), "--banner-timeout", "0.2", "--allow-unreached",
               "--robot", str(FOUR_AXIS)]
        for name, port in ports(sims).items():
            cmd += ["--port", f"{name}={port}"]
        code, err = _interrupt(cmd, log, 5, list(sims.values()))
        assert code == 130, err
        assert ": Ctrl-C: feed hold, then soft reset. Every board is stopped." in err
        assert "Every board is stopped." in err
        stop = records(log)[-1]
        assert stop["kind"] == "stop" and stop["position_known"]
        for name, sim in sims.items():
            position = sim.machine_position()
            time.sleep(0.1)
            assert sim.machine_position() == position and sim.state == "Idle"
            rt = [r["text"] for r in records(log)
                  if r["kind"] == "rt" and r.get("board") == name and r["text"] != "?"]
            assert rt[-2:] == ["!", "0x18"] or rt[-1:] == ["0x18"]
        for sim in sims.values():
            sim.time_scale = FAST
        assert execute(two_tool_plan_path, ports(sims), log, "--resume", str(log),
                       robot=FOUR_AXIS) == 0
        assert_finished(sims, four_axis, two_tool_plan_path, log)
    finally:
        close_all(sims)


def test_a_plan_runs_on_the_robot_it_records_and_ends_at_its_totals(four_axis, tmp_path,
                                                                     capsys):
    """What `make demo` then `drake-cath execute out/demo/plan.json --simulator --yes` does,
    on a small plan: no --robot (the plan's own), to the end, every board at the plan's
    totals within one microstep and the rotation's quantisation."""
    plan = two_tool_plan()
    plan.extra["robot"] = four_axis.record()
    plan.result["reached"] = True
    path = plan.write(tmp_path / "plan.json")
    assert main(["execute", str(path), "--simulator", "--yes", "--simulator-time-scale",
                 str(FAST)]) == 0
    logs = list(tmp_path.glob("plan-run-*.jsonl"))  # beside the plan
    assert len(logs) == 1
    complete = records(logs[0])[-1]
    assert complete["kind"] == "complete"
    first, last = plan.steps[0], plan.steps[-1]
    l = plan.segment_length_mm
    for c in four_axis.controllers:
        for axis, here in zip(c.axes, complete["wpos"][c.name]):
            j = plan.tool_names.index(axis.tool)
            total = (last.segments[j] - first.segments[j]) * l if axis.dof == "insertion" \
                else last.rotation_deg[j] - first.rotation_deg[j]
            # one microstep, half a microstep of quantisation, GRBL's 3-decimal report
            assert abs(here - total) <= 1.5 * axis.resolution + 0.5e-3, (c.name, axis)
