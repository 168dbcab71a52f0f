"""Goals and avoid regions by branch (drake_cath.planning.goals) on the generated type I arch:
the goal and avoid tests, the plan file's goal form (drake_cath.plan/2, /1 still read), the
geodesic to a goal region, and a branch-goal plan."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from drake_cath.anatomy.anatomy import load_anatomy
from drake_cath.cli import main
from drake_cath.core.errors import DrakeCathError
from drake_cath.core.plan_file import BRANCH_PLAN_FORMAT, PLAN_FORMAT, read_plan
from drake_cath.core.units import MM
from drake_cath.planning.goals import BranchAvoidSpec, BranchGoalSpec
from drake_cath.planning.planner import Task
from drake_cath.planning.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT / "models" / "anatomy" / "arch_type1.yaml"
SCENARIO = ROOT / "models" / "scenarios" / "lcca_default.yaml"


@pytest.fixture(scope="module")
def anatomy():
    return load_anatomy(ARCH)


def centreline_point_W(anatomy, branch: str, depth_mm: float) -> np.ndarray:
    line = anatomy.branches.line(branch)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line.points_mm, axis=0),
                                                        axis=1))])
    p_A = np.array([np.interp(depth_mm, s, line.points_mm[:, k]) for k in range(3)]) * MM
    return anatomy.X_WAp @ p_A


def task_with(anatomy, goal=None, avoid=None) -> Task:
    scenario = dataclasses.replace(load_scenario(SCENARIO), goal=goal, avoid=avoid)
    return Task.from_anatomy(anatomy, scenario)


def test_branch_goal_is_reached_in_the_branch_at_the_depth(anatomy):
    task = task_with(anatomy, BranchGoalSpec("LCCA", [20.0, 40.0]), [])
    assert task.goal_form == "branch"
    assert task.reached(centreline_point_W(anatomy, "LCCA", 25.0))
    assert not task.reached(centreline_point_W(anatomy, "LCCA", 15.0))
    assert not task.reached(centreline_point_W(anatomy, "LCCA", 45.0))
    assert not task.reached(centreline_point_W(anatomy, "LSA", 25.0))
    assert task.tip_distance_m(centreline_point_W(anatomy, "LCCA", 25.0)) == 0.0
    assert task.tip_distance_m(centreline_point_W(anatomy, "LCCA", 15.0)) == \
        pytest.approx(5.0 * MM, abs=0.3 * MM)
    name, depth = task.tip_branch(centreline_point_W(anatomy, "LCCA", 25.0))
    assert name == "LCCA" and depth == pytest.approx(25.0 * MM, abs=0.3 * MM)


def test_branch_avoid_is_entered_by_any_node_deeper_than_beyond(anatomy):
    task = task_with(anatomy, BranchGoalSpec("LCCA", [20.0, None]),
                     [BranchAvoidSpec("LSA", 3.0)])
    assert task.avoid == []  # the branch form replaces the anatomy's spheres
    start = anatomy.p_WB[None]
    assert task.entered_avoid(np.vstack([start, centreline_point_W(anatomy, "LSA", 5.0)])) \
        == "LSA"
    assert task.entered_avoid(np.vstack([start, centreline_point_W(anatomy, "LSA", 1.0)])) \
        is None
    assert task.entered_avoid(np.vstack([start, centreline_point_W(anatomy, "BCA", 10.0)])) \
        is None


def test_point_goal_stays_the_default(anatomy):
    task = task_with(anatomy)
    assert task.goal_form == "point" and task.branch_of is None
    assert [a.name for a in task.avoid] == [a.name for a in anatomy.spec.avoid]
    assert task.reached(task.p_W_target + [0.0, 0.0, 1.9 * MM])
    assert not task.reached(task.p_W_target + [0.0, 0.0, 2.1 * MM])
    assert "form" not in task.goal_record()


def test_the_branch_plan_is_format_2_and_format_1_is_still_read(tmp_path):
    out = tmp_path / "out"
    code = main(["plan", "--scenario", str(SCENARIO), "--out", str(out), "--no-viz",
                 "--verify-with", "none", "--max-explored", "120"])
    assert code == 0
    data = json.loads((out / "plan.json").read_text())
    assert data["format"] == BRANCH_PLAN_FORMAT
    assert data["goal"]["form"] == "branch"
    assert data["goal"]["branch"] == {"branch": "LCCA", "depth_mm": [20.0, None]}
    assert data["goal"]["avoid_branches"] == [{"branch": "LSA", "beyond_mm": 3.0},
                                              {"branch": "BCA", "beyond_mm": 3.0}]
    tip = data["result"]["tip_branch"]
    assert tip["branch"] == "LCCA" and tip["depth_mm"] >= 20.0
    plan = read_plan(out / "plan.json")
    assert plan.goal_form == "branch"
    # The same plan as a /1 point-goal file reads too.
    data["format"] = PLAN_FORMAT
    for key in ("form", "branch", "avoid_branches"):
        del data["goal"][key]
    (tmp_path / "p1.json").write_text(json.dumps(data))
    assert read_plan(tmp_path / "p1.json").goal_form == "point"
    data["format"] = "drake_cath.plan/9"
    (tmp_path / "p9.json").write_text(json.dumps(data))
    with pytest.raises(DrakeCathError, match="plan/1"):
        read_plan(tmp_path / "p9.json")


def test_the_study_judges_success_by_the_branch_goal(straight_up, tmp_path):
    """The straight-up plan (tests/conftest.py) ends in the descending aorta at depth D along
    the aorta's centreline; with the goal `aorta, [D - 1.2, D + 1.2]` an axial shift b of
    the vessels moves the tip's depth by ~0.75 b (the aorta still bends there), so b within
    ±1 mm succeeds and ±2 mm fails. The paper's point criterion is reported beside it."""
    anatomy = load_anatomy(ARCH)
    tip_W = anatomy.X_WAp @ (np.asarray(straight_up.plan.steps[-1].tip_mm) * MM)
    ids, depth = anatomy.branch_of_W(tip_W[None])
    assert anatomy.branches.lines[int(ids[0])].name == "aorta"
    d_mm = float(depth[0]) / MM
    scenario = straight_up.scenario.read_text() + (
        f"goal: {{branch: aorta, depth_mm: [{d_mm - 1.2:.3f}, {d_mm + 1.2:.3f}]}}\navoid: []\n")
    path = tmp_path / "branch.yaml"
    path.write_text(scenario)
    out = tmp_path / "study"
    assert main(["study", "--scenario", str(path), "--plan", str(straight_up.plan_path),
                 "--out", str(out), "--axis-range", "b_mm=-2:2:1", "--axis-range",
                 "a_mm=0:0:1", "--axis-range", "alpha_deg=0:0:1", "--no-joint",
                 "--workers", "1"]) == 0
    study = json.loads((out / "study.json").read_text())
    rows = {r["b_mm"]: r for r in study["rows"] if r["a_mm"] == 0 and r["alpha_deg"] == 0}
    assert [rows[b]["success"] for b in (-2.0, -1.0, 0.0, 1.0, 2.0)] == \
        [False, True, True, True, False]
    assert all(rows[b]["tip_branch"]["branch"] == "aorta" for b in rows)
    assert study["tolerance_ranges"]["b_mm"] == [-1.0, 1.0]
    assert "point_tolerance_ranges" in study
    assert rows[0.0]["point_success"]  # the plan reached its target point too
