"""`drake-cath plan` on the bundled type I arch with short, fast tasks: the plan file, its
replay through the statics, determinism, and every bad input."""

import json
from pathlib import Path

import numpy as np
import pytest

from drake_cath.cli import main
from drake_cath.core.errors import ConfigError
from drake_cath.core.plan_file import read_plan
from drake_cath.core.units import MM
from drake_cath.planning.planner import replay_steps
from drake_cath.planning.scenario import build_statics, load_scenario, with_overrides
from drake_cath.statics.program import Snopt
from drake_cath.statics.sqp import FastSqp

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT / "models" / "anatomy" / "arch_type1.yaml"

pytestmark = pytest.mark.skipif(not ARCH.is_file(), reason="default arch not generated yet")


def _scenario(tmp_path, name="s", statics=None, **fields) -> Path:
    lines = [f"name: {name}", f"anatomy: {ARCH}", "tools: [radifocus_glidewire_035]",
             "initial_insertion_mm: [12.5]"]
    planner = fields.pop("planner", {})
    lines += [f"{k}: {json.dumps(v)}" for k, v in fields.items()]
    if statics is not None:
        lines.append(f"statics: {statics}")  # a tagged backend, e.g. !FastSqp {}
    if planner:
        lines.append("planner:")
        lines += [f"  {k}: {json.dumps(v)}" for k, v in planner.items()]
    path = tmp_path / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def straight_target_mm(tmp_path_factory):
    """Where the wire's tip is after a straight insertion to 31 segments (38.75 mm) up the
    descending aorta: a target the guided planner reaches by seven advances."""
    from drake_cath.anatomy.anatomy import load_anatomy
    scenario = load_scenario(_scenario(tmp_path_factory.mktemp("t")))
    anatomy = load_anatomy(ARCH)
    statics = build_statics(scenario, anatomy)
    result = statics.solve([31], [0.0])
    assert result.success
    p_A = anatomy.X_WAp.inverse().multiply(result.p_tip_W)
    return [round(float(x) / MM, 4) for x in p_A]


def test_plan_reaches_writes_plan_and_replays_from_v0(tmp_path, straight_target_mm, capsys):
    path = _scenario(tmp_path, target_mm=straight_target_mm,
                     planner={"mode": "guided", "max_explored": 15})
    out = tmp_path / "out"
    assert main(["plan", "--scenario", str(path), "--out", str(out), "--no-viz",
                 "--verbose"]) == 0
    captured = capsys.readouterr()
    assert "M=[10]" in captured.err and "reached" in captured.out
    plan = read_plan(out / "plan.json")
    assert plan.result["reached"] is True
    assert plan.result["tip_error_mm"] < plan.goal["tolerance_mm"]
    assert plan.steps[0].segments == [10] and plan.steps[0].insertion_mm == [12.5]
    assert all(s.insertion_mm[0] == pytest.approx(s.segments[0] * 1.25) for s in plan.steps)
    assert plan.provenance["mode"] == "guided" and plan.provenance["solver"] == "snopt"
    assert 0 <= plan.extra["max_penetration_mm"] <= 0.05
    assert plan.result["explored"] <= 15
    tree = json.loads((out / "tree.json").read_text())
    assert len(tree["attempts"]) == plan.result["explored"]
    # Replaying the steps through the statics from V(0) gives the recorded tips.
    scenario = load_scenario(path)
    from drake_cath.anatomy.anatomy import load_anatomy
    statics = build_statics(scenario, load_anatomy(ARCH))
    segments, rotations = plan.controls()
    results = replay_steps(statics, segments, rotations)
    tips = np.array([r.p_tip_W for r in results]) / MM
    assert np.max(np.linalg.norm(tips - np.array([s.tip_mm for s in plan.steps]), axis=1)) <= 0.1


def test_a_fast_plan_replays_with_snopt_to_the_same_tips(tmp_path, straight_target_mm, capsys):
    path = _scenario(tmp_path, target_mm=straight_target_mm,
                     planner={"mode": "guided", "max_explored": 15}, statics="!FastSqp {}")
    out = tmp_path / "out"
    assert main(["plan", "--scenario", str(path), "--out", str(out), "--no-viz",
                 "--check-with", "snopt"]) == 0
    assert "snopt replay" in capsys.readouterr().out
    plan = read_plan(out / "plan.json")
    assert plan.provenance["solver"] == "fast"
    check = plan.extra["check"]
    assert check["solver"] == "snopt" and check["steps_solved"] == len(plan.steps)
    assert check["max_tip_deviation_mm"] <= 1e-3 and check["reached"] is True
    assert check["tip_error_mm"] == pytest.approx(plan.result["tip_error_mm"], abs=1e-3)


def test_a_fast_plan_verified_by_snopt_records_the_agreement(tmp_path, straight_target_mm,
                                                            capsys):
    path = _scenario(tmp_path, target_mm=straight_target_mm, statics="!FastSqp {}",
                     planner={"mode": "guided", "max_explored": 15, "verify_with": "snopt"})
    out = tmp_path / "out"
    assert main(["plan", "--scenario", str(path), "--out", str(out), "--no-viz"]) == 0
    assert "every step reproduced" in capsys.readouterr().out
    verification = read_plan(out / "plan.json").extra["verification"]
    assert verification["solver"] == "snopt" and verification["agreed"] is True
    assert verification["discarded_moves"] == [] and verification["tolerance_mm"] == 0.1


def test_a_verifier_that_is_not_a_reference_solver_is_refused(tmp_path, capsys):
    path = _scenario(tmp_path, planner={"mode": "guided", "verify_with": "fast"})
    assert main(["plan", "--scenario", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "verify_with 'fast' is not a reference solver" in capsys.readouterr().err


def test_paper_mode_same_seed_same_plan(tmp_path, straight_target_mm):
    plans = []
    for run in range(2):
        path = _scenario(tmp_path, name=f"p{run}", target_mm=straight_target_mm,
                         planner={"mode": "paper", "max_explored": 6, "seed": 11})
        main(["plan", "--scenario", str(path), "--out", str(tmp_path / f"o{run}"), "--no-viz"])
        plans.append(json.loads((tmp_path / f"o{run}" / "plan.json").read_text()))
        trees = json.loads((tmp_path / f"o{run}" / "tree.json").read_text())
        plans[-1]["attempts"] = [(a["segments"], a["rotation_deg"]) for a in trees["attempts"]]
    a, b = plans
    assert a["steps"] == b["steps"] and a["attempts"] == b["attempts"]
    assert a["provenance"]["seed"] == 11 and a["provenance"]["mode"] == "paper"


def test_unreachable_target_reports_best_distance_and_saves_tree(tmp_path, capsys):
    # 6.25 mm of travel cannot take the wire from the descending aorta to the LCCA.
    path = _scenario(tmp_path, travel_mm=[6.25], planner={"mode": "guided", "max_explored": 8})
    out = tmp_path / "out"
    code = main(["plan", "--scenario", str(path), "--out", str(out), "--no-viz"])
    err = capsys.readouterr().err
    assert code == 1
    assert "target not reached: best tip distance" in err and "tree.json" in err
    assert "can be inserted at most 18.8 mm" in err or "at most 18.7 mm" in err
    tree = json.loads((out / "tree.json").read_text())
    best = min(n["distance_mm"] for n in tree["nodes"])
    assert f"{best:.2f} mm" in err
    plan = read_plan(out / "plan.json")
    assert plan.result["reached"] is False
    # Short of the target, far down the aorta: not beside it.
    assert plan.extra["miss"]["beside_target"] is False
    assert max(s.segments[0] for s in plan.steps) <= 15


def test_target_outside_lumen_refused_before_planning(tmp_path, capsys):
    path = _scenario(tmp_path, target_mm=[200.0, 0.0, 0.0])
    out = tmp_path / "out"
    assert main(["plan", "--scenario", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "outside the lumen" in err and "refused before planning" in err
    assert not out.exists()


def test_scenario_with_unknown_key_is_a_clear_error(tmp_path):
    path = _scenario(tmp_path, planner={"mode": "guided", "max_explord": 5})
    with pytest.raises(ConfigError, match="max_explord"):
        load_scenario(path)


def test_scenario_chooses_the_statics_backend_by_tag(tmp_path):
    assert load_scenario(_scenario(tmp_path)).statics == Snopt()
    s = load_scenario(_scenario(tmp_path, statics="!FastSqp {max_iterations: 50}"))
    assert s.statics == FastSqp(max_iterations=50)
    # --solver names the backend: the scenario's own (with its options) or a default one.
    assert with_overrides(s, solver="fast").statics == FastSqp(max_iterations=50)
    assert with_overrides(s, solver="snopt").statics == Snopt()
    with pytest.raises(ConfigError, match="got 'snoptt'"):
        with_overrides(s, solver="snoptt")


@pytest.mark.parametrize("statics, message", [
    ("!FastSQP {}", "tag value 'FastSQP'"),
    ("!FastSqp {max_iteration: 5}", "max_iteration"),
    ("!FastSqp {max_iterations: 0}", "'max_iterations' must be positive"),
    ("{solver: fast}", "chosen by a tag"),
    ("!Snopt", r"not valid YAML at line \d+, column \d+: expected a mapping node.*!Snopt \{\}"),
    ("[fast", r"not valid YAML at line \d+.*Fix the YAML syntax")])
def test_misspelt_statics_backend_is_a_clear_error(tmp_path, statics, message):
    path = _scenario(tmp_path, statics=statics)
    with pytest.raises(ConfigError, match=message) as error:
        load_scenario(path)
    assert path.name in str(error.value)


def test_scenario_with_missing_anatomy_is_a_clear_error(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("anatomy: nowhere/arch.yaml\ntools: [radifocus_glidewire_035]\n"
                    "initial_insertion_mm: [12.5]\n")
    with pytest.raises(ConfigError, match="anatomy file not found"):
        load_scenario(path)
    path.write_text("tools: [radifocus_glidewire_035]\ninitial_insertion_mm: [12.5]\n")
    with pytest.raises(ConfigError, match="missing 'anatomy'"):
        load_scenario(path)


def test_bundled_scenarios_load():
    for path in sorted((ROOT / "models" / "scenarios").glob("*.yaml")):
        s = load_scenario(path)
        assert s.anatomy_path().is_file() or "stEVE" in s.anatomy
        assert s.segment_length_mm == 1.25
        assert len(s.initial_insertion_mm) == len(s.tools)
        assert s.statics.name == "fast"
        assert all(d >= s.segment_length_mm for d in s.initial_insertion_mm)


@pytest.mark.slow
def test_guided_reaches_lcca_on_default_arch_without_entering_lsa(tmp_path):
    scenario_path = ROOT / "models" / "scenarios" / "lcca_default.yaml"
    out = tmp_path / "out"
    assert main(["plan", "--scenario", str(scenario_path), "--out", str(out), "--solver", "fast",
                 "--no-viz"]) == 0
    plan = read_plan(out / "plan.json")
    assert plan.result["reached"] and plan.result["tip_error_mm"] < 2.0
    assert plan.extra["max_penetration_mm"] <= 0.05
    # The scenario verifies: SNOPT reproduced every step of this plan.
    assert plan.extra["verification"]["solver"] == "snopt"
    assert plan.extra["verification"]["agreed"]
    from drake_cath.anatomy.anatomy import load_anatomy
    scenario = with_overrides(load_scenario(scenario_path), solver="fast")
    anatomy = load_anatomy(scenario.anatomy_path())
    statics = build_statics(scenario, anatomy)
    results = replay_steps(statics, *plan.controls())
    assert len(results) == len(plan.steps) and all(r.success for r in results)
    lsa = next(a for a in anatomy.avoid if a.name == "LSA")
    for step, r in zip(plan.steps, results):
        assert np.linalg.norm(r.p_tip_W / MM - step.tip_mm) <= 0.1
        nodes = r.p_W[: max(step.segments) + 1]
        assert np.all(np.linalg.norm(nodes - lsa.center_W, axis=1) >= lsa.radius_m)
        depth = anatomy.exact_signed_distance(nodes[1:])
        radius = statics.problem(r.segments, r.rotations_rad).node_radius[1: len(nodes)]
        assert np.min(depth - radius) >= -0.05 * MM


def test_a_tip_held_beside_the_target_is_reported_as_such():
    from drake_cath.anatomy.anatomy import load_anatomy
    from drake_cath.planning.cli import _beside_the_target
    from drake_cath.planning.plan_builder import best_tip_miss
    from drake_cath.planning.planner import Task
    anatomy = load_anatomy(ARCH)
    task = Task.from_anatomy(anatomy)
    q, eps_mm = task.p_W_target, task.tolerance_m / MM
    d_q = float(anatomy.exact_signed_distance(q)[0]) / MM
    across = np.cross(anatomy.X_WAp.rotation().matrix() @ np.array([0.15, 0.1, 1.0]),
                      [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)

    # The LCCA is 3.75 mm in radius: 2.9 mm off its axis the tip's centreline is within
    # d(q) - ε of the wall, where no point of the 2 mm goal ball is.
    wall_tip = q + 2.9 * MM * across
    d_tip = float(anatomy.exact_signed_distance(wall_tip)[0]) / MM
    assert d_tip < d_q - eps_mm
    record = best_tip_miss(task, wall_tip)
    assert record["beside_target"]
    assert record["tip_wall_distance_mm"] == pytest.approx(d_tip, abs=1e-6)
    assert record["goal_wall_distance_mm"] == pytest.approx([d_q - eps_mm, d_q + eps_mm],
                                                            abs=1e-6)
    text = _beside_the_target(record, eps_mm)
    assert "held the tip nearer the wall than any point of the goal" in text
    assert f"{d_tip:.2f} mm from the vessel wall" in text
    assert f"{d_q - eps_mm:.2f}-{d_q + eps_mm:.2f}" in text
    # At the target; in the band (short or long, not beside); far from the target.
    for tip in (q, q + 1.2 * MM * across, q + 40 * MM * across):
        assert not best_tip_miss(task, tip)["beside_target"]
    assert _beside_the_target(best_tip_miss(task, q), eps_mm) == ""
    assert _beside_the_target(None, eps_mm) == ""


def test_the_smooth_field_reaches_as_far_as_the_tools(tmp_path):
    """Past the field's reach the smooth distance reads 'outside', a wall the mesh does not
    have. Its default reach (the bundled tools' 100 mm travel + 20 mm) covers a wire started
    12.5 mm in; one started 30 mm in reaches 130 mm, so its field goes to 130 + 20 mm."""
    from drake_cath.anatomy.anatomy import DEFAULT_REACH_M
    from drake_cath.planning.setup import (
        field_reach_m,
        load_scenario_anatomy,
        tools_reach_m,
    )
    assert DEFAULT_REACH_M == pytest.approx(120 * MM)
    for insertion_mm, tools_mm, field_mm in ((12.5, 112.5, 120.0), (30.0, 130.0, 150.0)):
        scenario = load_scenario(_scenario(tmp_path, name=f"s{insertion_mm:g}",
                                           initial_insertion_mm=[insertion_mm]))
        tools = scenario.tool_specs()
        assert tools_reach_m(scenario, tools) == pytest.approx(tools_mm * MM)
        assert field_reach_m(scenario, tools) == pytest.approx(field_mm * MM)
        assert load_scenario_anatomy(scenario).field_region_A()[2] == \
            pytest.approx(field_mm * MM)


def test_an_anatomy_whose_field_stops_short_of_the_tools_is_refused(tmp_path):
    from drake_cath.anatomy.anatomy import load_anatomy
    from drake_cath.core.errors import PlanningError
    from drake_cath.planning.setup import make_setup
    scenario = load_scenario(_scenario(tmp_path, initial_insertion_mm=[30.0]))
    short = load_anatomy(ARCH, reach_m=0.1)
    with pytest.raises(PlanningError, match=r"field reaches 100\.0 mm .* tools reach 130\.0 mm"):
        make_setup(scenario, short)
