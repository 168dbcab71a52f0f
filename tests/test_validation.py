"""The statics against the exact elastica and exact arcs (`drake-cath validate`)."""

import json
import subprocess
import sys

import pytest

from drake_cath.statics.validation import default_reference_path, run_validation

pytestmark = pytest.mark.skipif(not default_reference_path().is_file(),
                                reason="../shared/reference is absent")


@pytest.fixture(scope="module")
def report():
    return run_validation()


def test_cantilevers_within_three_thousandths_at_ten_segments(report):
    cantilevers = [c for c in report["cases"] if c["reference"] != "exact arc"]
    assert len(cantilevers) == 8 * 3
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


def test_cli_json_shape():
    out = subprocess.run([sys.executable, "-m", "drake_cath.cli", "validate", "--json"],
                         capture_output=True, text=True, check=True).stdout
    data = json.loads(out)
    assert set(data) == {"cases", "convergence_order"}
    assert set(data["cases"][0]) == {"name", "N", "tip_error_over_L", "reference"}
