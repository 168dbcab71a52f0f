"""A command prints its own progress and summary; the libraries' log lines (Drake's "Meshcat
listening for connections at ..." for the Meshcat that records replay.html) only with
--verbose."""

from pathlib import Path

import pytest

from drake_cath.cli import main

ROOT = Path(__file__).resolve().parents[1]
ARCH = ROOT / "models" / "anatomy" / "arch_type1.yaml"
MESHCAT_LINE = "Meshcat listening for connections"

pytestmark = pytest.mark.skipif(not ARCH.is_file(), reason="default arch not generated yet")


@pytest.fixture
def short_scenario(tmp_path) -> Path:
    """Four explored configurations with 6.25 mm of travel: a plan that misses the target in
    about a second, then writes replay.html and plan.png all the same."""
    path = tmp_path / "short.yaml"
    path.write_text(f"name: short\nanatomy: {ARCH}\ntools: [radifocus_glidewire_035]\n"
                    "initial_insertion_mm: [12.5]\ntravel_mm: [6.25]\n"
                    "planner: {mode: guided, max_explored: 4}\n")
    return path


@pytest.mark.parametrize("verbose", [False, True])
def test_plan_prints_drakes_log_lines_only_with_verbose(short_scenario, tmp_path, capfd, caplog,
                                                        verbose):
    out = tmp_path / "out"
    argv = ["plan", "--scenario", str(short_scenario), "--out", str(out)]
    assert main(argv + (["--verbose"] if verbose else [])) == 1  # target not reached
    assert (out / "replay.html").is_file()
    captured = capfd.readouterr()
    assert "drake-cath plan: short" in captured.out  # the command's own summary
    # Under pytest a logged line goes to caplog's handler instead of stderr: look in both.
    printed = captured.out + captured.err + caplog.text
    assert (MESHCAT_LINE in printed) == verbose
