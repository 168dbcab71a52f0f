"""The truth world's hub dead band (systems/hub_loss.py): after each reversal of the rotation
the hub turns up to the dead band w before the tip follows; the first turn from V(0) is
engaged. Hand-worked sequences, in the pure formula and in the HubLoss System of a diagram."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_cath.core.errors import ConfigError
from drake_cath.loop.truth import TruthSpec
from drake_cath.systems.hub_loss import HubLoss, actual_rotation_sequence

W_DEG = 4.0
# Commanded (deg) -> tip (deg), w = 4°: forward 30 turns 30; back 10 loses 4 (24); forward 20
# loses 4 (40); back 2 < w does not turn the tip; back 28 loses 4 (14).
COMMANDED = [0.0, 30.0, 20.0, 40.0, 38.0, 10.0]
TIP = [0.0, 30.0, 24.0, 40.0, 40.0, 14.0]
# Backward first: engaged that way; the reversal loses 4 (-24).
COMMANDED_BACK = [0.0, -30.0, -20.0]
TIP_BACK = [0.0, -30.0, -24.0]


def sequence(commanded_deg, loss=0.0, band_deg=W_DEG, initial_deg=0.0):
    rad = np.radians(np.array(commanded_deg)[:, None] + initial_deg)
    tips = actual_rotation_sequence(rad, [math.radians(initial_deg)], loss,
                                    math.radians(band_deg))
    return np.degrees(tips[:, 0]) - initial_deg


def test_the_dead_band_formula():
    np.testing.assert_allclose(sequence(COMMANDED), TIP, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sequence(COMMANDED_BACK), TIP_BACK, rtol=0, atol=1e-9)
    # About another V(0) rotation the same turns give the same tip turns.
    np.testing.assert_allclose(sequence(COMMANDED, initial_deg=-110.0), TIP, rtol=0,
                               atol=1e-9)
    # Beside a fraction loss of 0.5: the hub turns 0, 15, 10, 20, 19, 5 and the tip follows
    # it as above (15, then 14, 20, 20, 9).
    np.testing.assert_allclose(sequence(COMMANDED, loss=0.5), [0, 15, 14, 20, 20, 9],
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(sequence(COMMANDED, band_deg=0.0), COMMANDED, rtol=0,
                               atol=1e-9)


def test_hub_loss_system_applies_the_dead_band_step_by_step():
    T = 0.5
    # Two tools, the second only turning forward (no loss); insertions pass through.
    rows = np.array([[10e-3 + k * 1e-3, math.radians(c), 8e-3, math.radians(5.0 * k)]
                     for k, c in enumerate(COMMANDED)])
    times = T * np.arange(len(rows) + 1)
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        times, np.vstack([rows, rows[-1:]]).T)))
    hub = builder.AddSystem(HubLoss([0.0, 0.0], 0.0, math.radians(W_DEG), T))
    builder.Connect(source.get_output_port(), hub.GetInputPort("commanded_configuration_m_rad"))
    simulator = Simulator(builder.Build())
    context = hub.GetMyContextFromRoot(simulator.get_context())
    for k in range(len(rows)):
        simulator.AdvanceTo((k + 0.5) * T)
        v = hub.GetOutputPort("configuration_m_rad").Eval(context)
        np.testing.assert_allclose(v[0::2], rows[k, 0::2], rtol=0, atol=0)
        np.testing.assert_allclose(np.degrees(v[1::2]), [TIP[k], 5.0 * k], rtol=0, atol=1e-9)


def test_truth_spec_reads_the_dead_band():
    assert TruthSpec.parse("hub_deadband_deg=3,hub_loss=0.1").hub_deadband_deg == 3.0
    with pytest.raises(ConfigError, match="hub_deadband_deg"):
        TruthSpec.parse("hub_deadband_deg=-1")
