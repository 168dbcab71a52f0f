"""Where the route turns off a branch of the way (drake_cath.planning.goals.BranchGoal.way_exits)
and the guided heuristic's dead end past it, on the generated bovine arch, whose LCCA leaves the
BCA trunk partway up: the exit is the LCCA's ostium measured on the BCA's polyline by brute
force, the root vessel has none, and the field's distance falls up the trunk only to the exit."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from drake_cath.core.units import MM
from drake_cath.planning.guided import build_geodesic
from drake_cath.planning.scenario import load_scenario
from drake_cath.planning.setup import make_setup
from drake_cath.planning.targets import target_scenario

ROOT = Path(__file__).resolve().parents[1]
ANATOMY = ROOT / "models" / "anatomy"
BOVINE = ROOT / "models" / "scenarios" / "lcca_bovine.yaml"


@pytest.fixture(scope="module")
def bovine():
    return make_setup(load_scenario(BOVINE))


def nearest_depth_on_polyline_mm(points_mm: np.ndarray, q_mm: np.ndarray) -> float:
    """The arclength of the point of a polyline nearest q, by projecting on every segment."""
    a, b = points_mm[:-1], points_mm[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", q_mm - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    gap = np.linalg.norm(a + t[:, None] * ab - q_mm, axis=1)
    k = int(np.argmin(gap))
    lengths = np.linalg.norm(ab, axis=1)
    return float(lengths[:k].sum() + t[k] * lengths[k])


def test_the_bovine_lcca_route_turns_off_the_bca_at_the_lcca_ostium(bovine):
    branches = bovine.anatomy.branches
    goal = bovine.task.branch_goal
    assert goal.way_exits_record(bovine.task.branch_names)[0][0] == "BCA"
    assert len(goal.way_exits) == 1
    exit_mm = goal.way_exits[0][1] / MM
    expected = nearest_depth_on_polyline_mm(branches.line("BCA").points_mm,
                                            branches.line("LCCA").points_mm[0])
    assert exit_mm == pytest.approx(expected, abs=0.25)  # the labels' resampling step
    # The generator's LCCA axis leaves the trunk's axis 7 mm up (bovine_lcca_offset_mm); its
    # ostium, the first sample outside the trunk's lumen, lies farther up.
    assert 7.0 < exit_mm < branches.line("BCA").length_mm


@pytest.mark.parametrize("stem, target", [("arch_type1", "LCCA"), ("arch_bovine", "LSA")])
def test_a_target_leaving_the_root_vessel_has_no_exit(stem, target):
    setup = make_setup(target_scenario(ANATOMY / f"{stem}.yaml", target))
    assert setup.task.branch_goal.way_exits == ()


def trunk_points_W(anatomy, depths_mm):
    line = anatomy.branches.line("BCA")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line.points_mm, axis=0),
                                                        axis=1))])
    p_A = np.stack([np.interp(depths_mm, s, line.points_mm[:, k]) for k in range(3)], axis=1)
    return np.array([anatomy.X_WAp @ (p * MM) for p in p_A])


def test_the_heuristic_leads_up_the_trunk_to_the_exit_not_to_the_crotch(bovine, tmp_path,
                                                                        monkeypatch):
    monkeypatch.setenv("DRAKE_CATH_CACHE", str(tmp_path))
    task, anatomy = bovine.task, bovine.anatomy
    exit_mm = task.branch_goal.way_exits[0][1] / MM
    depths = np.arange(0.0, anatomy.branches.line("BCA").length_mm, 0.5)
    p_W = trunk_points_W(anatomy, depths)
    # Past the exit a point is off the route (the heuristic's g is infinite there).
    past = task.past_way_exits(p_W)
    assert np.array_equal(past[np.abs(depths - exit_mm) > 0.25],
                          (depths > exit_mm)[np.abs(depths - exit_mm) > 0.25])
    field = build_geodesic(task, anatomy, bovine.statics, bovine.space)
    g = field(p_W)
    up_to_exit = depths <= exit_mm - 2 * field.spacing_m / MM
    assert np.all(np.isfinite(g[up_to_exit])) and np.all(np.diff(g[up_to_exit]) < 0)
    # Without the exit the shortest path of a point runs up the trunk past it, to the fork's
    # crotch, and leaves the trunk there: the field's minimum along the trunk lies past the
    # exit, where no tool turned into the LCCA in 1500 solves (docs/results.md).
    no_exit = dataclasses.replace(task, branch_goal=dataclasses.replace(task.branch_goal,
                                                                        way_exits=()))
    g_old = build_geodesic(no_exit, anatomy, bovine.statics, bovine.space)(p_W)
    assert depths[int(np.argmin(g_old))] > exit_mm + 2.0
