"""The Ray backend gives the same rows as the local process pool, on a local Ray instance the
test starts (2 CPUs, no dashboard) and stops."""

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from drake_cath.study import execution as study_exec  # noqa: E402
from drake_cath.study.cli import execute  # noqa: E402
from drake_cath.study.grid import AxisRange, GridSpec, grid_points  # noqa: E402


@pytest.fixture(scope="module")
def source(straight_up):
    return study_exec.WorldSource(str(straight_up.scenario), str(straight_up.plan_path),
                                  GridSpec().frame)


def small_grid():
    spec = GridSpec()
    spec.one_axis.axes = ["a_mm", "b_mm", "alpha_deg"]
    spec.one_axis.a_mm = AxisRange(-14.0, 7.0, 7.0)  # -14 puts the start outside the lumen
    spec.one_axis.b_mm = AxisRange(-4.0, 1.0, 2.0)
    spec.one_axis.alpha_deg = AxisRange(-3.0, 3.0, 3.0)
    spec.joint.pairs = []
    return grid_points(spec)


def test_ray_matches_the_local_pool(source):
    points = small_grid()
    local = execute(source, points, workers=2, quiet=True)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert ray.is_initialized()
        remote = execute(source, points, backend="ray", quiet=True)
    finally:
        ray.shutdown()
    assert not ray.is_initialized()
    assert len(remote) == len(local) == len(points)
    kinds = set()
    for a, b in zip(local, remote):
        assert (a["a_mm"], a["b_mm"], a["alpha_deg"]) == (b["a_mm"], b["b_mm"], b["alpha_deg"])
        assert a["success"] == b["success"] and a["failure"] == b["failure"]
        if a["tip_error_mm"] is None:
            assert b["tip_error_mm"] is None
        else:
            assert b["tip_error_mm"] == pytest.approx(a["tip_error_mm"], abs=1e-6)
            assert np.allclose(a["tips_mm"], b["tips_mm"], atol=1e-6)
        kinds.add("ok" if a["success"] else a["failure"].split(":")[0])
    # The grid exercises successes and two failure modes, so agreement means something.
    assert {"ok", "stalled", "start outside lumen"} <= kinds
