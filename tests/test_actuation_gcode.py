"""Plan -> G-code for a robot: the paper's drive train, δ = M·l and quantised rotations, the
statics' quasi-static sub-steps in order on every board, one inverse-time duration per
sub-step, and every host-side limit refused before anything is sent."""

import math
import re

import numpy as np
import pytest

from drake_cath.actuation.gcode import SYNC, build_program
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.grbl_settings import (load_checked_robot, read_settings_comments,
                                                read_settings_file)
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan, two_tool_plan
from drake_cath.cli import main
from drake_cath.core.paths import HARDWARE_DIR
from drake_cath.core.plan_file import read_plan
from drake_cath.core.substeps import quasi_static_substeps


@pytest.fixture(scope="module")
def robot():
    return load_checked_robot(HARDWARE_DIR / "paper_guidewire_robot.yaml")


@pytest.fixture(scope="module")
def four_axis():
    return load_checked_robot(HARDWARE_DIR / "four_axis_robot.yaml")


def test_settings_file_holds_the_drive_train_with_arithmetic(robot):
    path = robot.settings_path(robot.controllers[0])
    settings = read_settings_file(path)
    assert settings[100] == 3200 and settings[101] == 1.3333333
    assert settings[20] == 0 and settings[1] == 255
    comments = read_settings_comments(path)
    assert "200" in comments[100] and "16" in comments[100] and "1 mm" in comments[100]
    assert "80/12" in comments[101] and "0.75" in comments[101]


def _parse_dry_run(text):
    moves = []
    for line in text.splitlines():
        m = re.match(r"^G1 X(\S+) Y(\S+) F(\S+) ; \[wire\] plan step (\d+) "
                     r"\(sub-step (\d+)/(\d+)\)", line)
        if m:
            moves.append((int(m.group(4)), int(m.group(5)), int(m.group(6)), float(m.group(1)),
                          float(m.group(2))))
    return moves


def test_dry_run_totals_equal_the_plan(tmp_path, capsys, robot):
    # Rotations that are not multiples of the 0.75 deg microstep exercise the quantisation.
    sequence = ((10, 0.0), (13, 10.0), (15, 20.0), (18, -7.0), (18, 33.3), (22, 33.3),
                (21, 100.0))
    plan = synthetic_guidewire_plan(sequence)
    path = plan.write(tmp_path / "plan.json")
    assert main(["execute", str(path), "--dry-run"]) == 0
    text = capsys.readouterr().out
    moves = _parse_dry_run(text)
    x_axis, y_axis = robot.controllers[0].axes
    l, (m0, r0) = plan.segment_length_mm, sequence[0]
    last = {step: (x, y) for step, s, n, x, y in moves if s == n}
    for k, (segments, rotation) in enumerate(sequence[1:], start=1):
        x, y = last[k]
        assert abs(x - (segments - m0) * l) <= 0.5 * x_axis.resolution  # δ = M·l from V(0)
        assert abs(y - (rotation - r0)) <= 0.5 * y_axis.resolution
        assert y == round((rotation - r0) / y_axis.resolution) * y_axis.resolution
    assert "[wire] X range stage 0.000..15.000 of 0..100 mm" in text
    assert text.count(SYNC + " ; [wire]") == len(moves)  # every sub-step ends with G4 P0


def test_sub_steps_are_the_statics_sub_steps(four_axis):
    plan = two_tool_plan()
    program = build_program(plan, four_axis)
    segments, rotations = plan.controls()
    expected = []
    for k in range(1, len(plan.steps)):
        for m, t in quasi_static_substeps(segments[k - 1], rotations[k - 1], segments[k],
                                          rotations[k]):
            expected.append((k, tuple(int(v) for v in m), tuple(np.degrees(t))))
    got = [(m.step, m.segments, m.rotation_deg) for m in program.moves]
    assert [(k, s) for k, s, _ in got] == [(k, s) for k, s, _ in expected]
    for (_, _, r), (_, _, r_expected) in zip(got, expected):
        assert r == pytest.approx(r_expected, abs=1e-9)
    # Both boards move in the sub-steps where both tools move, with one duration.
    both = [m for m in program.moves if all(b.lines for b in m.boards)]
    assert both
    for m in both:
        assert len({b.motion_line.split(" F")[1] for b in m.boards}) == 1
    # a sub-step is at most one segment and 10 degrees per tool from the last
    for a, b in zip(program.moves, program.moves[1:]):
        assert max(abs(x - y) for x, y in zip(a.segments, b.segments)) <= 1
        assert max(abs(x - y) for x, y in zip(a.rotation_deg, b.rotation_deg)) <= 10 + 1e-9


def test_inverse_time_feed_bounds_each_sub_step(robot):
    program = build_program(synthetic_guidewire_plan(), robot)
    x_axis, y_axis = robot.controllers[0].axes
    for move in program.moves:
        board = move.boards[0]
        if board.motion_line is None:
            continue
        f = move.inverse_time_per_min  # the move lasts 1/F minutes
        dx, dy = board.delta
        assert abs(dx) * f <= x_axis.feed_per_min + 1e-9
        assert abs(dy) * f <= y_axis.feed_per_min + 1e-9
        slowest = max(abs(dx) / x_axis.feed_per_min, abs(dy) / y_axis.feed_per_min)
        assert slowest * f == pytest.approx(1.0, rel=2e-3)  # the limiting axis runs at its feed


def test_plan_beyond_stage_travel_is_refused(robot):
    # The guidewire inserts 8 segments (10 mm) a step from 12.5 mm to 122.5 mm: 110 mm of stage.
    sequence = [(10 + 8 * k, 0.0) for k in range(12)]
    with pytest.raises(PlanRefused, match=r"outside its 0\.\.100 mm travel; refused before"):
        build_program(synthetic_guidewire_plan(sequence), robot)


def test_plan_that_moves_an_undriven_dof_is_refused(robot):
    plan = synthetic_guidewire_plan()
    plan.steps[3].segments[1] += 2
    plan.steps[3].insertion_mm[1] += 2 * plan.segment_length_mm
    with pytest.raises(PlanRefused, match=r"moves the insertion of tool 2 'glidecath_5f'.*"
                                          r"does not drive; plan for this robot: put `robot:"):
        build_program(plan, robot)


def test_two_tool_robot_refuses_a_catheter_rotation():
    robot = load_checked_robot(HARDWARE_DIR / "two_tool_robot.yaml")
    plan = two_tool_plan()
    with pytest.raises(PlanRefused, match="rotation of tool 2 'vertebral_catheter_5f'"):
        build_program(plan, robot)
    for step in plan.steps:
        step.rotation_deg[1] = 0.0
    program = build_program(plan, robot)
    assert [a.grbl_axis for a in robot.controllers[0].axes] == ["X", "Y", "Z"]
    assert all(re.match(r"^G1 X\S+ Y\S+ Z\S+ F\S+$", m.boards[0].motion_line)
               for m in program.moves if m.boards[0].lines)


def test_limits_are_refused(robot):
    plan = synthetic_guidewire_plan()
    with pytest.raises(PlanRefused, match="insertion feed 500"):
        build_program(plan, robot, feeds={"insertion": 500.0})
    with pytest.raises(PlanRefused, match="more than the 10.0 mm allowed per step"):
        build_program(synthetic_guidewire_plan(((10, 0.0), (20, 0.0))), robot)
    with pytest.raises(PlanRefused, match="beyond \\[wire\\] Y's \\+/-1080 deg"):
        build_program(synthetic_guidewire_plan([(10, 0.0)] + [(10, 170.0 * k)
                                                              for k in range(1, 8)]), robot)
    bad = synthetic_guidewire_plan()
    bad.steps[2].insertion_mm[0] += 0.5
    with pytest.raises(PlanRefused, match="is not M·l"):
        build_program(bad, robot)
    program = build_program(plan, robot)
    assert math.isclose(program.target(program.num_moves)["wire"][0], 23.75)


def test_shipped_synthetic_plan_is_the_builder_output():
    shipped = read_plan(HARDWARE_DIR / "synthetic_plan.json")
    built = synthetic_guidewire_plan()
    assert shipped.steps == built.steps and shipped.tools == built.tools
    assert "SYNTHETIC" in shipped.provenance["note"]
