"""`drake-cath plan --anatomy A --target BRANCH` (drake_cath.planning.targets): the default
scenario and avoid regions per target, and every bad input refused before planning."""

import time
from pathlib import Path

import pytest
import yaml

from drake_cath.cli import main
from drake_cath.planning.targets import DEFAULT_TOOLS, target_scenario

ROOT = Path(__file__).resolve().parents[1]
ANATOMY = ROOT / "models" / "anatomy"
SCENARIOS = ROOT / "models" / "scenarios"


@pytest.mark.parametrize("stem, target, avoided", [
    ("arch_type1", "LCCA", {"BCA", "LSA"}),
    ("arch_type1", "RCCA", {"RSA", "LCCA", "LSA"}),
    ("arch_type2", "RSA", {"RCCA", "LCCA", "LSA"}),
    ("arch_type3", "LSA", {"BCA", "LCCA"}),
    ("arch_type1", "BCA", {"LCCA", "LSA"}),
    ("arch_bovine", "LCCA", {"RCCA", "RSA", "LSA"}),
])
def test_default_avoid_regions_are_the_targets_siblings_on_the_way(stem, target, avoided):
    scenario = target_scenario(ANATOMY / f"{stem}.yaml", target)
    assert scenario.goal.branch == target and scenario.goal.depth_mm == [20.0, None]
    assert {a.branch for a in scenario.avoid} == avoided
    assert scenario.tools == DEFAULT_TOOLS and scenario.planner.mode == "guided"


def refused(capsys, argv, message, tmp_path):
    out = tmp_path / "out"
    start = time.perf_counter()
    assert main(["plan", *argv, "--out", str(out), "--no-viz"]) == 2
    assert time.perf_counter() - start < 60  # before any planning
    err = capsys.readouterr().err
    assert message in err, err
    assert not (out / "plan.json").exists()


def test_a_target_the_anatomy_does_not_have_is_refused(tmp_path, capsys):
    refused(capsys, ["--anatomy", str(ANATOMY / "arch_type1.yaml"), "--target", "RVA"],
            "has no branch 'RVA'", tmp_path)


def test_a_goal_depth_beyond_the_branch_is_refused(tmp_path, capsys):
    refused(capsys, ["--anatomy", str(ANATOMY / "arch_type1.yaml"), "--target", "LCCA",
                     "--depth-mm", "500"], "beyond the branch's labelled length", tmp_path)


def test_an_avoid_branch_that_is_the_targets_parent_is_refused(tmp_path, capsys):
    scenario = yaml.safe_load((SCENARIOS / "lcca_bovine.yaml").read_text()
                              .replace("!FastSqp {}", "{}"))
    scenario.pop("statics")
    scenario["anatomy"] = str(ANATOMY / "arch_bovine.yaml")
    scenario["avoid"] = [{"branch": "LSA", "beyond_mm": 3}, {"branch": "BCA", "beyond_mm": 3}]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(scenario))
    refused(capsys, ["--scenario", str(path)], "avoid branch 'BCA' is on the way", tmp_path)


def unlabelled_arch(tmp_path) -> Path:
    spec = yaml.safe_load((ANATOMY / "arch_type1.yaml").read_text())
    spec["mesh"] = str(ANATOMY / spec["mesh"])
    spec["branches"] = [{k: v for k, v in b.items() if k not in ("parent", "centerline")}
                        for b in spec["branches"]]
    path = tmp_path / "unlabelled.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def test_a_branch_goal_on_an_anatomy_without_labels_is_refused(tmp_path, capsys):
    anatomy = unlabelled_arch(tmp_path)
    refused(capsys, ["--anatomy", str(anatomy), "--target", "LCCA"], "has no branch labels",
            tmp_path)
    scenario = (SCENARIOS / "lcca_default.yaml").read_text().replace(
        "anatomy: ../anatomy/arch_type1.yaml", f"anatomy: {anatomy}")
    path = tmp_path / "s.yaml"
    path.write_text(scenario)
    refused(capsys, ["--scenario", str(path)], "has no branch labels", tmp_path)


def test_scenario_or_anatomy_with_target_is_required(tmp_path, capsys):
    refused(capsys, ["--anatomy", str(ANATOMY / "arch_type1.yaml")], "--target", tmp_path)
