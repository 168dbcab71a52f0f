"""Contact statics in the torus tube, warm starts and failure reporting."""

import numpy as np
import pytest

from drake_cath.core.lumen import TubeLumen
from drake_cath.statics.telescoping import TelescopingStatics
from drake_cath.core.tools import load_tool
from drake_cath.statics.validation import TORUS_BEND_RADIUS_M, TORUS_LUMEN_RADIUS_M, torus_centreline_guess, torus_tube_case

M_CONTACT = 120  # long enough that the wire leans on the wall in several places


@pytest.fixture(scope="module")
def snopt_contact():
    statics, theta = torus_tube_case("snopt")
    return statics, theta, statics.solve([M_CONTACT], [theta],
                                         warm_start=torus_centreline_guess(M_CONTACT))


def test_pushed_wire_rests_on_the_wall_in_several_places(snopt_contact):
    statics, _, result = snopt_contact
    assert result.success, result.status
    assert len(result.contact_nodes) >= 3
    # Contacts are not all at the tip: the body leans on the wall too.
    assert result.contact_nodes.min() < M_CONTACT // 2 + 10
    # Independent check of penetration with the analytic torus distance.
    rho = np.hypot(result.p_W[:, 0], result.p_W[:, 1])
    off_centreline = np.hypot(rho - TORUS_BEND_RADIUS_M, result.p_W[:, 2])
    penetration = off_centreline + statics.tools[0].radius_m - TORUS_LUMEN_RADIUS_M
    assert penetration.max() <= 1e-6
    assert result.max_violation_m <= 1e-6
    # Segments keep their length: consecutive nodes are a chord apart, never more than l.
    gaps = np.linalg.norm(np.diff(result.p_W, axis=0), axis=1)
    assert np.all(gaps <= statics.l * (1 + 1e-12)) and np.all(gaps > 0.99 * statics.l)


def test_ipopt_and_snopt_agree_in_contact():
    """Both solvers, cold from the rest shape, reach the same equilibrium against the wall.
    (At longer insertions the tube has several equilibria and cold solves may pick different
    ones; IPOPT is also far slower there, so the comparison uses M = 40.)"""
    results = {}
    for solver in ("snopt", "ipopt"):
        statics, theta = torus_tube_case(solver)
        results[solver] = statics.solve([40], [theta])
        assert results[solver].success, results[solver].status
        assert results[solver].max_violation_m <= 1e-6
        assert len(results[solver].contact_nodes) >= 1
    snopt, ipopt = results["snopt"], results["ipopt"]
    assert abs(ipopt.energy_J - snopt.energy_J) <= 1e-6 * abs(snopt.energy_J)
    assert np.abs(ipopt.p_W - snopt.p_W).max() <= 1e-6


def test_quasi_static_insertion_is_warm_started_and_contacts_the_wall():
    statics, theta = torus_tube_case("snopt")
    result = None
    for m in range(20, 41):
        previous = result
        result = statics.solve([m], [theta], warm_start=result)
        assert result.success, (m, result.status)
    # The new segment's guess continued the tip of the previous shape.
    problem = statics.problem([41], [theta])
    guess = statics.initial_guess(problem, result)
    assert np.array_equal(guess[:40], result.gamma) and np.array_equal(guess[40], result.gamma[-1])
    assert previous is not None and len(result.contact_nodes) >= 1
    assert result.p_tip_W.shape == (3,) and result.R_tip_W.shape == (3, 3)


def test_infeasible_start_is_reported_not_returned_as_a_shape():
    wire = load_tool("radifocus_glidewire_035")
    # The introducer sits 20 mm outside a 5 mm tube, pointing away from it.
    lumen = TubeLumen(0.005, origin=(0, 0, 0), axis=(0, 0, 1))
    statics = TelescopingStatics([wire], 1.25e-3, [0.02, 0, 0], np.column_stack(
        [[0, 1, 0], [0, 0, 1], [1, 0, 0]]), lumen)
    result = statics.solve([10], [0.0])
    assert not result.success
    assert result.p_W is None and result.gamma is None and result.p_tip_W is None
    assert result.max_violation_m > 1e-3


def test_a_move_follows_the_quasi_static_path_in_sub_steps():
    """statics.move from an equilibrium takes at most one segment and 10° per solve: a move
    of 4 segments and 25° is the same as solving M+1, M+2, M+3, M+4 in turn with the rotation
    shared out evenly (ceil(25/10) = 3 < 4 sub-steps)."""
    statics, theta = torus_tube_case("fast")
    start = statics.solve([30], [theta], warm_start=torus_centreline_guess(30))
    assert start.success, start.status
    turn = np.radians(25.0)
    moved = statics.move(start, [34], [theta + turn])
    by_hand = start
    for k in range(1, 5):
        by_hand = statics.solve([30 + k], [theta + turn * k / 4], warm_start=by_hand)
    assert moved.success and by_hand.success
    np.testing.assert_allclose(moved.p_W, by_hand.p_W, rtol=0, atol=1e-15)
    # A move from nothing is a cold solve.
    np.testing.assert_array_equal(statics.move(None, [30], [theta]).p_W,
                                  statics.solve([30], [theta]).p_W)
