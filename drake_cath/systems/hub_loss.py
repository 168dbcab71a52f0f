"""HubLoss: the rotation that reaches the tools when the hub loses a fraction of each turn and
has a dead band (backlash) on every reversal.

    .. pydrake_system::

        name: HubLoss
        input_ports:
        - commanded_configuration_m_rad
        output_ports:
        - configuration_m_rad

Insertions pass through. Each rotation first loses a fixed fraction of every commanded turn
from V(0): θ0 + (1 - loss)·(θ - θ0), θ0 the rotation at V(0). Then the dead band w: the tip
turns with the hub until the hub reverses; after a reversal the hub turns up to w before the
tip follows again (a reversal shorter than w does not turn the tip at all). The first turn
from V(0) is taken as engaged (no loss): the slack is met only on a reversal. Both are the
truth world's, not known to the controller.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_cath.core.errors import DrakeCathError


def turned_rotations(commanded_rad, initial_rad, loss: float) -> np.ndarray:
    """What the hub turns to: each commanded turn from V(0) less the hub's fraction loss."""
    initial = np.asarray(initial_rad, float)
    return initial + (1.0 - loss) * (np.asarray(commanded_rad, float) - initial)


def deadband_step(hub_rad, tip_rad, side, band_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The tip after the hub moved to `hub_rad`, from the tip at `tip_rad`: (tip, side).

    `side` per tool is +1 after the first turn was forward, -1 backward, 0 before any turn.
    The tip stays within [hub, hub + w] on side +1 and [hub - w, hub] on side -1 (a play
    operator of width w), so it follows the hub without loss in the first turn's direction
    and only after w of hub travel following each reversal."""
    hub, tip = np.asarray(hub_rad, float), np.asarray(tip_rad, float)
    side = np.asarray(side, float)
    moved = np.abs(hub - tip) > 1e-12
    side = np.where((side == 0) & moved, np.sign(hub - tip), side)
    lo = np.where(side > 0, hub, hub - band_rad)
    hi = np.where(side < 0, hub, hub + band_rad)
    tip = np.where(side == 0, hub, np.clip(tip, lo, hi))
    return tip, side


def actual_rotation_sequence(commanded_rad, initial_rad, loss: float,
                             band_rad: float) -> np.ndarray:
    """(steps, tools): the tips' rotations over a sequence of commanded rotations from V(0)."""
    tip = np.asarray(initial_rad, float).copy()
    side = np.zeros_like(tip)
    out = []
    for commanded in np.atleast_2d(np.asarray(commanded_rad, float)):
        tip, side = deadband_step(turned_rotations(commanded, initial_rad, loss), tip, side,
                                  band_rad)
        out.append(tip.copy())
    return np.array(out)


class HubLoss(LeafSystem):
    """With a dead band the hub has state (each tool's tip rotation and side), updated once per
    `step_duration_s` (PlanSource's step) at the step's start; the output is the dead band
    applied to the current command from that state, the same before and after the update."""

    def __init__(self, initial_rotations_rad, loss: float, deadband_rad: float = 0.0,
                 step_duration_s: float | None = None):
        super().__init__()
        self.initial = np.asarray(initial_rotations_rad, float)
        self.loss = float(loss)
        self.deadband_rad = float(deadband_rad)
        n = 2 * len(self.initial)
        self._commanded = self.DeclareVectorInputPort("commanded_configuration_m_rad", n)
        self._state = None
        if self.deadband_rad > 0.0:
            if not step_duration_s:
                raise DrakeCathError("HubLoss with a dead band needs the step duration.")
            self._state = self.DeclareDiscreteState(
                np.concatenate([self.initial, np.zeros_like(self.initial)]))
            self.DeclarePeriodicDiscreteUpdateEvent(step_duration_s, 0.0, self._update)
        self.DeclareVectorOutputPort("configuration_m_rad", BasicVector(n), self._calc)

    def _turned(self, context):
        v = np.array(self._commanded.Eval(context), float)
        hub = turned_rotations(v[1::2], self.initial, self.loss)
        if self._state is None:
            return v, hub, None
        state = context.get_discrete_state(self._state).get_value()
        m = len(self.initial)
        tip, side = deadband_step(hub, state[:m], state[m:], self.deadband_rad)
        return v, tip, side

    def _update(self, context, discrete_state):
        _, tip, side = self._turned(context)
        discrete_state.get_mutable_vector(self._state).SetFromVector(np.concatenate([tip, side]))

    def _calc(self, context, output):
        v, tip, _ = self._turned(context)
        v[1::2] = tip
        output.SetFromVector(v)
