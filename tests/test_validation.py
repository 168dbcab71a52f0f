"""The statics against the exact elastica and exact arcs (`drake-cath validate`), and the
elastica itself."""

import json
import math
import os
import shutil
import subprocess
import sys

import pytest

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.paths import REPO_DIR
from drake_cath.statics.elastica import cantilever_references, reference_table
from drake_cath.statics.validation import ELASTICA_REFERENCE, load_reference

SHARED_REFERENCE = REPO_DIR.parent / "shared" / "reference" / "elastica_cantilever_results.json"
ELASTICA_KEYS = ("tip_deflection_over_L", "tip_x_over_L", "tip_angle_deg",
                 "root_curvature_times_L")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """`drake-cath validate --json` run outside the repository from a copy of the package that
    has no ../shared beside it."""
    root = tmp_path_factory.mktemp("validate")
    checkout = root / "checkout"
    shutil.copytree(REPO_DIR / "drake_cath", checkout / "drake_cath",
                    ignore=shutil.ignore_patterns("__pycache__"))
    assert not (checkout.parent / "shared").exists()
    out = subprocess.run([sys.executable, "-m", "drake_cath.cli", "validate", "--json"],
                         cwd=root, env=dict(os.environ, PYTHONPATH=str(checkout)),
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out)


def test_cli_json_shape(report):
    assert set(report) == {"cases", "convergence_order", "capstan"}
    for case in report["cases"]:
        assert set(case) == {"name", "N", "tip_error_over_L", "reference"}


def test_cantilevers_within_three_thousandths_at_ten_segments(report):
    cantilevers = [c for c in report["cases"] if c["reference"] != "exact arc"]
    assert len(cantilevers) == 8 * 3
    assert {c["reference"] for c in cantilevers} == {ELASTICA_REFERENCE}
    for case in cantilevers:
        if case["N"] == 10:
            assert case["tip_error_over_L"] <= 3e-3, case


def test_second_order_convergence(report):
    assert report["convergence_order"] >= 1.8


def test_exact_cases_to_1e9(report):
    exact = [c for c in report["cases"] if c["reference"] == "exact arc"]
    assert {c["name"] for c in exact} == {"prebent_arc", "overlap_arc", "telescoped_arcs"}
    for case in exact:
        assert case["tip_error_over_L"] <= 1e-9, case


def test_capstan_force_ratio_within_two_percent(report):
    """A wire pulled over an arc φ of a post: pull with friction / frictionless = e^{μφ}."""
    rows = report["capstan"]["cases"]
    assert {(r["mu"], r["phi_deg"]) for r in rows} == \
        {(mu, phi) for mu in (0.05, 0.1, 0.2) for phi in (60, 120, 180)}
    for row in rows:
        assert abs(row["wrap_deg"] - row["phi_deg"]) < 5.0, row  # the wire does wrap
        assert row["force_ratio"] == pytest.approx(math.exp(row["mu"] * math.radians(
            row["phi_deg"])), rel=0.02), row


def test_capstan_from_the_friction_solve_within_two_percent(report):
    """The same wire moved with friction in the shapes: pulled in T e^{μφ}, paid out
    T e^{-μφ}, from the solved wire's force balance (statics/friction.py)."""
    rows = report["capstan"]["friction_solve"]
    assert {(r["mu"], r["phi_deg"], r["direction"]) for r in rows} == \
        {(mu, phi, d) for mu in (0.05, 0.1, 0.2) for phi in (60, 120, 180)
         for d in ("pull", "pay_out")}
    for row in rows:
        sign = 1.0 if row["direction"] == "pull" else -1.0
        assert row["force_ratio"] == pytest.approx(math.exp(sign * row["mu"] * math.radians(
            row["phi_deg"])), rel=0.02), row
    # Not the linearised 1 + μφ that one lagging iteration gives (1.63 at μ = 0.2, φ = π).
    pull = next(r for r in rows if r["direction"] == "pull" and r["mu"] == 0.2 and
                r["phi_deg"] == 180)
    assert pull["force_ratio"] > 1 + 0.2 * math.pi + 0.15


def test_elastica_matches_the_shared_reference():
    if not SHARED_REFERENCE.is_file():
        pytest.skip(f"{SHARED_REFERENCE} is absent")
    shared = {(r["case"], float(r["load"])): r for r in json.loads(SHARED_REFERENCE.read_text())}
    ours = {(r["case"], r["load"]): r for r in reference_table()}
    assert set(ours) == set(shared)
    for key, row in ours.items():
        for name in ELASTICA_KEYS:
            assert row[name] == pytest.approx(shared[key][name], rel=1e-8), (key, name)


def test_elastica_small_loads_follow_linear_theory():
    """Euler-Bernoulli: δ/L = α/3 (end load), β/8 (uniform load), to O(load²) relative."""
    load = 1e-3
    (end,) = cantilever_references("end", [load])
    (udl,) = cantilever_references("udl", [load])
    assert end.tip_deflection_over_L == pytest.approx(load / 3, rel=1e-5)
    assert udl.tip_deflection_over_L == pytest.approx(load / 8, rel=1e-5)


def test_elastica_end_load_root_moment_balances_the_load():
    """The root moment EI κ(0) equals the end load times its lever arm, P·x_tip."""
    for result in cantilever_references("end"):
        assert result.root_curvature_times_L == pytest.approx(
            result.load * result.tip_x_over_L, rel=1e-9)


def test_reference_option_reads_another_table(tmp_path):
    path = tmp_path / "table.json"
    path.write_text(json.dumps([{"case": "end", "load": 2, "tip_deflection_over_L": 0.5}]))
    reference, label = load_reference(path)
    assert label == "table.json"
    assert reference[("end", 2.0)]["tip_deflection_over_L"] == 0.5
    with pytest.raises(DrakeCathError, match="not found"):
        load_reference(tmp_path / "missing.json")
