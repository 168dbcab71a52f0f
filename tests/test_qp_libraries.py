"""The fast SQP's hand-written wall QP against DAQP, an independent dual active-set solver, on
the QPs of a warm insertion and rotation in the torus (where the wire leans on the wall)."""

import math

import numpy as np
import pytest

from drake_cath.planning import qp_bench
from drake_cath.statics import qp as fast_qp
from drake_cath.statics.sqp import python_loop_only
from drake_cath.statics.validation import torus_tube_case

daqp = pytest.importorskip("daqp")


def recorded_qps(monkeypatch, statics, steps):
    records, solve = [], fast_qp.dual_active_set

    def recording(L, A, z, c, lam0, tolerance, max_iterations):
        out = solve(L, A, z, c, lam0, tolerance, max_iterations)
        records.append(qp_bench.QpRecord(L, A, z, c, lam0, out[0], out[1]))
        return out

    monkeypatch.setattr(fast_qp, "dual_active_set", recording)
    previous = None
    with python_loop_only():  # the compiled loop calls the QP kernel inside numba
        for M, theta in steps:
            previous = statics.solve([M], [theta], warm_start=previous)
            assert previous.success and previous.solver == "fast"
    return records


def test_the_hand_qp_is_daqps_solution_on_the_sqps_own_qps(monkeypatch):
    statics, theta = torus_tube_case("fast")
    steps = [(m, theta) for m in range(1, 47)] + [(46, theta + math.radians(5 * k))
                                                 for k in range(1, 4)]
    records = recorded_qps(monkeypatch, statics, steps)
    assert sum(np.count_nonzero(q.lam > 0) >= 2 for q in records) >= 10  # contacts to test
    for q in records:
        p, lam = qp_bench._daqp(q, warm=True)
        assert p is not None
        assert np.max(np.abs(p - q.p)) <= 1e-8 * max(1.0, np.max(np.abs(q.p)))
        assert np.max(np.abs(lam - q.lam), initial=0.0) <= 1e-6 * max(np.max(q.lam), 1e-12)
        assert np.array_equal(lam > 1e-9 * max(np.max(q.lam), 1e-12), q.lam > 0)
