"""Plan -> G-code for the paper's actuator: arithmetic, dry-run totals, host-side refusals."""

import math
import re

import pytest

from drake_cath.actuation.gcode import build_program
from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.mechanism import (load_mechanism, read_settings_comments,
                                            read_settings_file)
from drake_cath.actuation.synthetic_plan import synthetic_guidewire_plan
from drake_cath.cli import main


@pytest.fixture(scope="module")
def mechanism():
    return load_mechanism("hardware/paper_actuator.yaml")


def test_mechanism_resolution_is_the_paper_drive_train(mechanism):
    # T6x1 lead screw (1 mm/rev), 200 full steps, 1/16 microstepping.
    assert mechanism.insertion.steps_per_mm == 200 * 16 / 1.0 == 3200
    # 80-tooth motor gear on a 12-tooth wire gear: 2400 wire degrees per motor turn.
    assert mechanism.rotation.steps_per_deg == pytest.approx(3200 / 2400, rel=1e-15)
    assert mechanism.rotation.resolution_deg == pytest.approx(0.75, rel=1e-15)
    assert mechanism.insertion.stage_travel_mm == 100.0


def test_settings_file_holds_the_mechanism_settings_with_arithmetic(mechanism):
    settings = read_settings_file(mechanism.settings_path())
    assert settings[100] == 3200 and settings[101] == 1.3333333
    assert settings[20] == 0 and settings[1] == 255
    comments = read_settings_comments(mechanism.settings_path())
    assert "200" in comments[100] and "16" in comments[100] and "1 mm" in comments[100]
    assert "80/12" in comments[101] and "0.75" in comments[101]


def _parse_dry_run(text):
    moves = []
    for line in text.splitlines():
        m = re.match(r"^G1 X(\S+) Y(\S+) F(\S+) ; step (\d+): M=(\d+)", line)
        if m:
            moves.append((int(m.group(4)), float(m.group(1)), float(m.group(2)),
                          float(m.group(3))))
    syncs = [int(m.group(1)) for m in re.finditer(r"^G4 P0 ; step (\d+) done$", text, re.M)]
    return moves, syncs


def test_dry_run_totals_equal_the_plan(tmp_path, capsys, mechanism):
    # Rotations that are not multiples of the 0.75 deg microstep exercise the quantisation.
    sequence = ((10, 0.0), (13, 10.0), (15, 20.0), (18, -7.0), (18, 33.3), (22, 33.3),
                (21, 100.0))
    plan = synthetic_guidewire_plan(sequence)
    path = plan.write(tmp_path / "plan.json")
    assert main(["execute", str(path), "--dry-run"]) == 0
    text = capsys.readouterr().out
    moves, syncs = _parse_dry_run(text)
    assert syncs == list(range(1, len(sequence)))  # every step ends with G4 P0
    l, (m0, r0) = plan.segment_length_mm, sequence[0]
    res_x, res_y = mechanism.insertion.resolution_mm, mechanism.rotation.resolution_deg
    by_step = {step: (x, y, f) for step, x, y, f in moves}
    for k, (segments, rotation) in enumerate(sequence[1:], start=1):
        x, y, _ = by_step[k]
        assert abs(x - (segments - m0) * l) <= 0.5 * res_x  # δ = M·l from V(0)
        assert abs(y - (rotation - r0)) <= 0.5 * res_y
        assert y == round((rotation - r0) / res_y) * res_y  # whole microsteps
    final_x, final_y, _ = by_step[len(sequence) - 1]
    assert final_x == pytest.approx((sequence[-1][0] - m0) * l, abs=0.5 * res_x)
    assert final_y == pytest.approx(sequence[-1][1] - r0, abs=0.5 * res_y)
    assert "stage travel used 0.000..15.000 of 0..100 mm" in text


def test_inverse_time_feed_bounds_each_step(mechanism):
    plan = synthetic_guidewire_plan()
    program = build_program(plan, mechanism)
    feed_x, feed_y = mechanism.insertion.feed_mm_min, mechanism.rotation.feed_deg_min
    for move in program.moves:
        if move.motion_line is None:
            continue
        f = move.inverse_time_per_min  # the move lasts 1/F minutes
        assert abs(move.dx_mm) * f <= feed_x + 1e-9 and abs(move.dy_deg) * f <= feed_y + 1e-9
        slowest = max(abs(move.dx_mm) / feed_x, abs(move.dy_deg) / feed_y)
        assert slowest * f == pytest.approx(1.0, rel=2e-3)  # the limiting axis runs at its feed


def test_plan_beyond_stage_travel_is_refused(mechanism):
    # The guidewire inserts 8 segments (10 mm) a step from 12.5 mm to 122.5 mm: 110 mm of stage.
    sequence = [(10 + 8 * k, 0.0) for k in range(12)]
    with pytest.raises(PlanRefused, match=r"outside its 0\.\.100 mm travel; refused before"):
        build_program(synthetic_guidewire_plan(sequence), mechanism)


def test_plan_that_moves_the_catheter_is_refused(mechanism):
    plan = synthetic_guidewire_plan()
    plan.steps[3].segments[1] += 2
    plan.steps[3].insertion_mm[1] += 2 * plan.segment_length_mm
    with pytest.raises(PlanRefused, match=r"moves tool 2 'glidecath_5f'.*drives only tool 1"):
        build_program(plan, mechanism)


def test_limits_are_refused(mechanism):
    plan = synthetic_guidewire_plan()
    with pytest.raises(PlanRefused, match="insertion feed 500"):
        build_program(plan, mechanism, insertion_feed_mm_min=500.0)
    with pytest.raises(PlanRefused, match="jumps"):
        build_program(synthetic_guidewire_plan(((10, 0.0), (20, 0.0))), mechanism)
    with pytest.raises(PlanRefused, match="beyond the \\+/-1080 deg limit"):
        build_program(synthetic_guidewire_plan([(10, 0.0)] + [(10, 170.0 * k)
                                                              for k in range(1, 8)]), mechanism)
    bad = synthetic_guidewire_plan()
    bad.steps[2].insertion_mm[0] += 0.5
    with pytest.raises(PlanRefused, match="is not M·l"):
        build_program(bad, mechanism)
    assert math.isclose(build_program(plan, mechanism).target(11)[0], 23.75)


def test_shipped_synthetic_plan_is_the_builder_output():
    from drake_cath.actuation.mechanism import REPO_HARDWARE_DIR
    from drake_cath.core.plan_file import read_plan
    shipped = read_plan(REPO_HARDWARE_DIR / "synthetic_plan.json")
    built = synthetic_guidewire_plan()
    assert shipped.steps == built.steps and shipped.tools == built.tools
    assert "SYNTHETIC" in shipped.provenance["note"]
