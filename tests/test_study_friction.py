"""The study's fourth axis, wall friction μ (study.grid FRICTION_AXIS), on a tiny grid: the
default arch with the default tools pushed 37.5 mm up the aorta onto the outer wall of the
arch. μ = 0 is the plan (its tips to the plan file's 1e-6 mm); μ > 0 replays with friction in
the shapes, so the tips move, by less than a millimetre at these coatings, further with μ."""

import json
from pathlib import Path

import numpy as np
import pytest

from drake_cath.cli import main
from drake_cath.planning.scenario import load_scenario
from drake_cath.study.replay import plan_from_controls

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "models" / "scenarios" / "lcca_default.yaml"
# Both tools advanced together from V(0) (the default plan's first steps): the wall contact
# begins at step 7 (40 segments, the arch's turn).
SEGMENTS = [[m, m] for m in range(10, 41, 3)]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("mu_study")
    plan = out / "plan.json"
    plan_from_controls(load_scenario(SCENARIO), SEGMENTS, [[0.0, 0.0]] * len(SEGMENTS), plan)
    assert main(["study", "--scenario", str(SCENARIO), "--plan", str(plan), "--out",
                 str(out / "study"), "--axis-range", "mu=0:0.1:0.05", "--no-joint",
                 "--workers", "1"]) == 0
    return json.loads((out / "study" / "study.json").read_text()), \
        json.loads(plan.read_text())


def test_mu_axis_replays_with_friction_in_the_shapes(study):
    document, plan = study
    rows = {r["mu"]: r for r in document["rows"]}
    assert sorted(rows) == [0.0, 0.05, 0.1]
    assert all(r["steps_run"] == len(SEGMENTS) for r in rows.values())
    assert np.allclose(rows[0.0]["tip_mm"], plan["steps"][-1]["tip_mm"], atol=1e-6)
    moved = [np.linalg.norm(np.subtract(rows[mu]["tip_mm"], rows[0.0]["tip_mm"]))
             for mu in (0.05, 0.1)]
    assert 1e-4 < moved[0] < moved[1] < 1.0, moved
    assert "mu" in document["tolerance_ranges"]


@pytest.mark.parametrize("extra, message", [
    (["--axis-range", "mu=0:1.5:0.5"], "outside [0, 1]"),
    (["--axis-range", "mu=0:0.1:0.05", "--closed-loop"], "mu axis replays open loop only")])
def test_bad_mu_axis_is_refused(tmp_path, capsys, extra, message):
    code = main(["study", "--scenario", str(SCENARIO), "--plan", str(tmp_path / "p.json"),
                 "--out", str(tmp_path), *extra])
    assert code == 2
    assert message in capsys.readouterr().err
