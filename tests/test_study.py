"""The robustness study against values known in closed form.

The test plan (tests/conftest.py, `straight_up`) is a real planner run that advances the
pre-bent guidewire straight up the default arch's descending aorta to a target on its way:
on these grids the wire never touches the wall, so moving the vessels leaves its shape
unchanged and only the target moves, to c + R(n, α)(t - c) + a ê_a + b ê_b. Every grid
point's success and tip error is then known exactly, and so is each tolerance range. The
lateral offset of the start from the aorta's wall (a round tube there) gives which points
put the introducer outside the lumen.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from drake_cath.cli import main
from drake_cath.study.grid import AxisRange, GridPoint, GridSpec, grid_points

REPO = Path(__file__).resolve().parents[1]


def moved_target_mm(case, a, b, alpha_deg):
    """Frame of the bundled arches: ê_a = +x (left), ê_b = +z (superior), n = ê_a × ê_b = -y;
    rotation about the start point (Rodrigues, written out independently of the module)."""
    n = np.array([0.0, -1.0, 0.0])
    t = math.radians(alpha_deg)
    v = case.target_mm - case.start_mm
    rotated = v * math.cos(t) + np.cross(n, v) * math.sin(t) + n * (n @ v) * (1 - math.cos(t))
    return case.start_mm + rotated + np.array([a, 0.0, b])


def expected(case, row, final_tip):
    d_start = case.aorta_radius_mm - abs(row["a_mm"])
    if d_start < 0.835:  # the 5 Fr catheter's radius (1.67 mm outer diameter)
        return None
    return float(np.linalg.norm(final_tip - moved_target_mm(case, row["a_mm"], row["b_mm"],
                                                           row["alpha_deg"])))


def run_study(scenario, plan, out, *extra):
    return main(["study", "--scenario", str(scenario), "--plan", str(plan), "--out", str(out),
                 *extra])


def test_grid_default_matches_the_paper_layout():
    points = grid_points(GridSpec())
    one_axis = [p for p in points if p.group in ("nominal", "a_mm", "b_mm", "alpha_deg")]
    assert len(one_axis) == 1 + 3 * 12  # ±15 in 2.5 steps per axis, sharing 0
    assert sorted({p.a_mm for p in one_axis}) == [-15 + 2.5 * i for i in range(13)]
    joint = [p for p in points if "+" in p.group]
    # 7 x 7 per pair at 5-unit steps, less the 13 points on the two one-axis lines.
    assert len(joint) == 3 * (49 - 13)
    assert AxisRange(-5, 10, 2.5).values() == [-5, -2.5, 0, 2.5, 5, 7.5, 10]


def test_rotation_turns_the_left_side_up():
    from drake_cath.study.grid import CoronalFrame, PerturbationFrame
    frame = CoronalFrame.from_spec(PerturbationFrame(), {"start": np.zeros(3)})
    p = frame.X_AAp(0.0, 0.0, 10.0) @ np.array([0.01, 0.0, 0.0])
    assert p[2] == pytest.approx(0.01 * math.sin(math.radians(10)), abs=1e-12)
    assert np.allclose(frame.X_AAp(2.0, -3.0, 0.0).translation(), [0.002, 0.0, -0.003])


def test_study_matches_closed_form_and_reproduces_the_plan(straight_up, tmp_path):
    case = straight_up
    scenario, plan_path, plan = case.scenario, case.plan_path, case.plan
    out = tmp_path / "out"
    code = run_study(scenario, plan_path, out, "--axis-range", "a_mm=-7:2:0.5",
                     "--axis-range", "b_mm=-5:2:0.5", "--axis-range", "alpha_deg=-4:4:2",
                     "--no-joint", "--workers", "2")
    assert code == 0
    study = json.loads((out / "study.json").read_text())
    rows = study["rows"]
    nominal = next(r for r in rows if r["group"] == "nominal")
    # The a = b = α = 0 replay reproduces the plan's own tips (issue 6, item 2).
    plan_tips = np.array([s.tip_mm for s in plan.steps])
    assert np.abs(np.array(nominal["tips_mm"]) - plan_tips).max() <= 0.1
    assert study["nominal_replay"]["reproduces_plan"]
    final_tip = plan_tips[-1]
    for row in rows:
        error = expected(case, row, final_tip)
        if error is None:
            assert row["failure"].startswith("start outside lumen"), row
            assert row["steps_run"] == 0
            continue
        assert row["tip_error_mm"] == pytest.approx(error, abs=1e-3), row
        assert row["success"] == (error < case.tolerance_mm), row
        if not row["success"]:
            assert row["failure"].startswith("stalled"), row
    # The contiguous successes around 0 in closed form.
    for axis, values in (("a_mm", np.arange(-7, 2.01, 0.5)), ("b_mm", np.arange(-5, 2.01, 0.5)),
                         ("alpha_deg", np.arange(-4, 4.01, 2))):
        ok = {}
        for v in values:
            row = {"a_mm": 0.0, "b_mm": 0.0, "alpha_deg": 0.0, axis: float(v)}
            e = expected(case, row, final_tip)
            ok[round(float(v), 6)] = e is not None and e < case.tolerance_mm
        keys = sorted(ok)
        i = j = keys.index(0.0)
        while i > 0 and ok[keys[i - 1]]:
            i -= 1
        while j + 1 < len(keys) and ok[keys[j + 1]]:
            j += 1
        assert study["tolerance_ranges"][axis] == [keys[i], keys[j]], axis
    csv_lines = (out / "study.csv").read_text().splitlines()
    assert len(csv_lines) == len(rows) + 1
    assert (out / "study_axes.png").stat().st_size > 10_000


def test_start_outside_lumen_points_are_reported_not_solved(straight_up, tmp_path):
    case = straight_up
    scenario, plan_path = case.scenario, case.plan_path
    out = tmp_path / "out"
    assert run_study(scenario, plan_path, out, "--axis-range", "a_mm=-12.5:12.5:12.5",
                     "--no-joint", "--workers", "1") == 0
    rows = {r["a_mm"]: r for r in json.loads((out / "study.json").read_text())["rows"]}
    for a in (-12.5, 12.5):
        assert rows[a]["failure"].startswith("start outside lumen")
        # The wall is |a| - 12.33 mm past the fixed introducer.
        d = float(rows[a]["failure"].split(" is ")[1].split(" mm")[0])
        assert d == pytest.approx(case.aorta_radius_mm - 12.5, abs=0.05)
    assert rows[0.0]["success"]


def test_plan_from_another_anatomy_is_refused(straight_up, tmp_path, capsys):
    case = straight_up
    scenario, plan_path = case.scenario, case.plan_path
    other = json.loads(plan_path.read_text())
    type2 = REPO / "models" / "anatomy" / "arch_type2.yaml"
    other["anatomy"]["sha256"] = next(line.split(": ")[1] for line in
                                      type2.read_text().splitlines()
                                      if line.startswith("sha256:"))
    other["anatomy"]["name"] = "arch_type2"
    bad = tmp_path / "other_plan.json"
    bad.write_text(json.dumps(other))
    assert run_study(scenario, bad, tmp_path / "out", "--axis-range", "a_mm=0:0:1",
                     "--no-joint") == 2
    err = capsys.readouterr().err
    assert "arch_type2" in err and "sha256" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "study.json").exists()


def test_bad_grid_is_refused(straight_up, tmp_path, capsys):
    case = straight_up
    scenario, plan_path = case.scenario, case.plan_path
    assert run_study(scenario, plan_path, tmp_path / "out", "--axis-range", "c_mm=0:1:1") == 2
    assert "unknown axis 'c_mm'" in capsys.readouterr().err


def test_worker_crash_is_reported_for_its_point(straight_up, tmp_path, monkeypatch):
    from drake_cath.study import execution as study_exec
    case = straight_up
    scenario, plan_path, plan = case.scenario, case.plan_path, case.plan
    monkeypatch.setenv(study_exec.CRASH_ENV, "0,-1,0")
    out = tmp_path / "out"
    assert run_study(scenario, plan_path, out, "--axis-range", "b_mm=-2:1:1", "--no-joint",
                     "--workers", "2") == 0
    rows = {r["b_mm"]: r for r in json.loads((out / "study.json").read_text())["rows"]}
    assert rows[-1.0]["failure"].startswith("worker crashed")
    final_tip = np.array(plan.steps[-1].tip_mm)
    for b in (-2.0, 0.0, 1.0):  # the other points ran normally, on a fresh pool if need be
        e = expected(case, rows[b], final_tip)
        assert rows[b]["tip_error_mm"] == pytest.approx(e, abs=1e-3)


def test_robust_plan_works_where_the_nominal_fails(straight_up, tmp_path):
    """Robust mode against b = +2.5 mm, then also a = -6 mm. The nominal plan ends within
    l/2 of the target (the guided search polishes its end), so it fails at b = +2.5 > ε; the
    first search must give a plan that works at b = 0 and +2.5 (a tip 0.5-2 mm above the
    target, a window wider than l), also when replayed by the study. The
    straight wire's tip cannot follow a 6 mm lateral shift of the target (it stays >= 6 mm
    off), so the second search fails, that sample is dropped and the first plan stands."""
    from drake_cath.study import execution as study_exec
    from drake_cath.study.robust import plan_robust
    from drake_cath.study.replay import replay_point
    case = straight_up
    scenario, plan_path = case.scenario, case.plan_path
    nominal_miss = np.linalg.norm(np.array(case.plan.steps[-1].tip_mm) -
                                  moved_target_mm(case, 0.0, 2.5, 0.0))
    assert nominal_miss > case.tolerance_mm
    spec = GridSpec()
    spec.robust.samples = [[0.0, 2.5, 0.0], [-6.0, 0.0, 0.0]]
    outcome = plan_robust(scenario, spec, tmp_path / "robust.json")
    assert outcome.reached and outcome.summary["samples"] == ["(a=0 mm, b=2.5 mm, α=0°)"]
    rounds = outcome.summary["rounds"]
    assert [r["reached"] for r in rounds] == [True, False]
    assert rounds[1]["worst_tip_error_mm"] > 6.0 - case.tolerance_mm
    assert outcome.summary["dropped_samples"][0].startswith("(a=-6 mm, b=0 mm, α=0°): unmet")
    shifted = GridPoint(0.0, 2.5, 0.0, "b_mm")
    for path, works in ((plan_path, False), (outcome.plan_path, True)):
        world = study_exec._world(study_exec.WorldSource(str(scenario), str(path),
                                                         spec.frame))
        assert replay_point(world, shifted)["success"] is works
        assert replay_point(world, GridPoint(0.0, 0.0, 0.0, "nominal"))["success"]


def test_moved_field_reads_the_nominal_field_at_the_same_place_in_the_vessels():
    """A vessel point p_A sits at X_WA p_A nominally and at X_WA X_AAp p_A after the motion:
    the moved field there must equal the nominal field at X_WA p_A (here f = its position)."""
    import types
    from pydrake.math import RigidTransform, RollPitchYaw
    from drake_cath.study.robust import MovedField, nominal_from_moved
    from drake_cath.study.grid import CoronalFrame, PerturbationFrame
    X_WA = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [0.01, -0.02, 0.03])
    X_AAp = CoronalFrame.from_spec(PerturbationFrame(), {"start": np.array([0.02, 0.0, 0.01])}
                                   ).X_AAp(3.0, -2.0, 10.0)
    nominal = types.SimpleNamespace(X_WAp=X_WA)
    moved = types.SimpleNamespace(X_WAp=X_WA @ X_AAp)
    identity = type("Identity", (), {"spacing_m": 1e-3, "__call__": lambda self, p: p})()
    moved_field = MovedField(identity, nominal_from_moved(nominal, moved))
    p_A = np.array([[0.005, 0.012, -0.004], [0.0, 0.03, 0.02]])
    p_W_moved = (X_WA @ X_AAp).multiply(p_A.T).T
    assert np.allclose(moved_field(p_W_moved), X_WA.multiply(p_A.T).T, atol=1e-15)


def test_adaptive_samples_keep_the_ends_and_try_the_near_misses():
    """Synthetic one-axis rows (ε = 2 mm): a holds on [-2.5, 0] and just misses at +2.5 (a
    stall 2.3 mm off) and, beyond, at -5 only by entering a branch; b holds at 0 alone and
    stalls 2.5 mm off at both ±2.5, where keeping both would span 5 mm > 2ε, so only one
    (the nearer miss, -2.5) is taken; α misses at ±2.5 by 9 mm, not a near miss, but with no
    near miss on that axis both neighbours are tried (a plan that grazes a branch's mouth
    fails on both sides of 0); a start outside the lumen is never a sample."""
    from drake_cath.study.robust import adaptive_samples

    def row(axis, value, success, failure="", error=None):
        r = {"a_mm": 0.0, "b_mm": 0.0, "alpha_deg": 0.0, "success": success,
             "failure": failure, "tip_error_mm": error}
        r[axis] = value
        return r

    stall = "stalled: ..."
    rows = [row("a_mm", 0.0, True, error=1.0),
            row("a_mm", -2.5, True, error=1.9), row("a_mm", -5.0, False, "entered BCA", 3.0),
            row("a_mm", 2.5, False, stall, 2.3), row("b_mm", -2.5, False, stall, 2.4),
            row("b_mm", 2.5, False, stall, 2.5), row("alpha_deg", -2.5, False, stall, 9.0),
            row("alpha_deg", 2.5, False, "entered LSA at step 3/9", 9.5)]
    assert adaptive_samples(rows, 2.0) == [[-2.5, 0.0, 0.0], [2.5, 0.0, 0.0],
                                           [0.0, -2.5, 0.0], [0.0, 0.0, -2.5],
                                           [0.0, 0.0, 2.5]]
    outside = [row("a_mm", 0.0, True, error=1.0),
               row("a_mm", 2.5, False, "start outside lumen: ...", None),
               row("a_mm", -2.5, False, "entered BCA", 12.0)]
    assert adaptive_samples(outside, 2.0) == [[-2.5, 0.0, 0.0]]
    # A branch goal's depth interval moves with its branch: both b near misses are kept.
    assert [0.0, 2.5, 0.0] in adaptive_samples(rows, 2.0, point_goal=False)
    assert [0.0, 2.5, 0.0] not in adaptive_samples(rows, 2.0)


SHARED = REPO.parent / "shared" / "anatomy" / "stEVE_dualdevicenav"


@pytest.mark.skipif(not SHARED.is_dir(), reason="needs ../shared/anatomy (the stEVE tree)")
def test_steve_needs_its_own_frame(tmp_path, capsys):
    """The stEVE tree's x runs toward the feet: the default (LPS) frame is refused, its grid
    file's frame is accepted and puts +b along -x."""
    from drake_cath.planning.scenario import load_scenario
    from drake_cath.study.replay import plan_from_controls
    scenario = REPO / "tests" / "data" / "lcca_steve.yaml"
    s = load_scenario(scenario)
    plan = tmp_path / "v0.json"
    plan_from_controls(s, [s.initial_segments()], [[0.0] * len(s.tools)], plan)
    assert run_study(scenario, plan, tmp_path / "a", "--axis-range", "b_mm=0:0:1") == 2
    assert "models/studies/steve_grid.yaml" in capsys.readouterr().err
    grid = REPO / "models" / "studies" / "steve_grid.yaml"
    assert run_study(scenario, plan, tmp_path / "b", "--grid", str(grid), "--axis-range",
                     "b_mm=0:2.5:2.5", "--workers", "1") == 0
    study = json.loads((tmp_path / "b" / "study.json").read_text())
    assert study["frame"]["axial_A"] == [-1.0, 0.0, 0.0]
    assert study["frame"]["normal_A"] == [0.0, 0.0, 1.0]
    assert study["nominal_replay"]["reproduces_plan"]


def test_robust_cli_widens_the_axial_range(straight_up, tmp_path):
    """`study --robust` with the sample b = +2 mm on b ∈ {-1, 0, 1, 2}: the straight wire's
    tip only moves along z, so a plan works at b exactly when its tip is within ε of the
    target shifted by b. The nominal range follows from the nominal tip; the robust plan
    must also reach at b = +2 (and so, its tip being within ε of both b = 0 and b = 2, at
    every b in between), and the table must carry both."""
    case = straight_up
    scenario, plan_path = case.scenario, case.plan_path
    grid = tmp_path / "grid.yaml"
    grid.write_text("robust:\n  samples: [[0.0, 2.0, 0.0]]\n")
    out = tmp_path / "out"
    assert run_study(scenario, plan_path, out, "--grid", str(grid), "--axis-range",
                     "b_mm=-1:2:1", "--no-joint", "--workers", "1", "--robust") == 0
    nominal = json.loads((out / "study.json").read_text())
    robust = json.loads((out / "robust" / "study.json").read_text())
    tip = np.array(case.plan.steps[-1].tip_mm)
    works = [b for b in (-1.0, 0.0, 1.0, 2.0)
             if np.linalg.norm(tip - moved_target_mm(case, 0.0, b, 0.0)) < case.tolerance_mm]
    assert 2.0 not in works, "the nominal plan must miss the sample for this test to mean much"
    assert nominal["tolerance_ranges"]["b_mm"] == [min(works), max(works)]
    low, high = robust["tolerance_ranges"]["b_mm"]
    assert high == 2.0 and low <= 0.0
    assert nominal["robust"]["tolerance_ranges"] == robust["tolerance_ranges"]
    assert robust["robust_planning"]["samples"] == ["(a=0 mm, b=2 mm, α=0°)"]
    assert robust["nominal_replay"]["reproduces_plan"]


def test_robust_mode_without_samples_is_refused(straight_up, tmp_path):
    """No robust.samples and no nominal study whose neighbours could serve: refused with a
    message naming the fix, before any planning."""
    from drake_cath.core.errors import PlanningError
    from drake_cath.study.robust import adaptive_samples, plan_robust
    with pytest.raises(PlanningError, match="give robust.samples in the grid spec"):
        plan_robust(straight_up.scenario, GridSpec(), tmp_path / "robust.json")
    # A nominal study that failed at 0 on every axis leaves no range to widen either.
    failed = []
    for axis in ("a_mm", "b_mm", "alpha_deg"):
        for value in (-2.5, 0.0, 2.5):
            row = {"a_mm": 0.0, "b_mm": 0.0, "alpha_deg": 0.0, "success": False,
                   "failure": "entered LSA at step 3/9", "tip_error_mm": 20.0}
            row[axis] = value
            failed.append(row)
    assert adaptive_samples(failed, 2.0) == []
    assert not (tmp_path / "robust.json").exists()


def test_a_widening_keeps_every_range_and_widens_one():
    from drake_cath.study.cli import widens
    before = {"a_mm": [-2.5, 0.0], "b_mm": [0.0, 0.0], "alpha_deg": None}
    assert widens(before, {"a_mm": [-2.5, 0.0], "b_mm": [0.0, 2.5], "alpha_deg": None})
    assert widens(before, {"a_mm": [-2.5, 0.0], "b_mm": [0.0, 0.0], "alpha_deg": [0, 5.0]})
    assert not widens(before, before)
    # wider on b but narrower on a: not kept
    assert not widens(before, {"a_mm": [0.0, 0.0], "b_mm": [-5.0, 5.0], "alpha_deg": None})


def test_a_widening_with_nothing_to_plan_against_keeps_the_last_robust_plan(tmp_path, monkeypatch,
                                                                            capsys):
    """When a robust plan's own study leaves no samples (every range empty), the next widening
    cannot plan: the study keeps the robust plan it has instead of failing."""
    import types

    from drake_cath.core.errors import PlanningError
    from drake_cath.study import cli as study_cli

    calls = []

    def plan_robust(scenario, spec, plan_path, **kwargs):
        calls.append(kwargs["nominal_plan"])
        if len(calls) > 1:
            raise PlanningError("robust mode has no perturbations to plan against")
        plan_path.parent.mkdir(parents=True, exist_ok=True)
        plan_path.write_text("{}")
        return types.SimpleNamespace(reached=True, plan_path=plan_path,
                                     summary={"stop_reason": "reached"})

    empty = {"a_mm": None, "b_mm": None, "alpha_deg": None}
    monkeypatch.setattr(study_cli, "plan_robust", plan_robust)
    monkeypatch.setattr(study_cli, "study_plan",
                        lambda *a, **k: {"tolerance_ranges": dict(empty), "rows": []})
    spec = GridSpec()
    spec.robust.widenings = 3
    args = types.SimpleNamespace(plan="nominal.json", scenario="s.yaml", solver=None)
    document = study_cli.widen_robustly(args, spec, {"rows": []}, tmp_path, {})
    assert len(calls) == 2 and document["robust_planning"]["widening"] == 1
    assert (tmp_path / "robust" / "plan.json").is_file()
    assert "widening 2 stopped" in capsys.readouterr().err
