"""The tools' own parameters estimated from the live frames seen so far: each tool's bend-angle
offset, the tools' relative bending stiffness, and the fraction of each turn the hub loses.

The frames and the commands sent are the data. A candidate set of parameters makes candidate
tools (adjusted_tools); the commanded history is replayed through their statics from V(0),
one quasi-static move per step as the plant made it (the shape depends on the path), and
each found frame is compared with the projection of the replayed shape at its step by the
lift's image cost (lift.views_cost_px). The parameters minimise the mean cost over the
frames plus a weak prior toward the nominal tools (a parameter the frames do not show stays
put), by scipy's bounded Powell search from the previous fit.

Only the stiffness ratios between the tools are seen: with rigid walls and no friction or
gravity in the statics, scaling every EI (and GJ) alike scales the elastic energy and leaves
its minimiser, every equilibrium shape, unchanged. So tool 0's EI is held and the others'
scales are relative to it.
"""

import dataclasses
import math
import time
from typing import Callable, Optional, Sequence

import numpy as np
from scipy import optimize

from drake_cath.core.configuration import segments_and_rotations
from drake_cath.core.tools import ToolSpec
from drake_cath.core.units import MM
from drake_cath.imaging.lift import views_cost_px
from drake_cath.imaging.segment import WireObservation

# The search's bounds and the prior's widths (cost (x / width)² pixels): a wire's pre-bend is
# shaped by hand and relaxes in the body, tens of degrees, stiffness spreads within ×2 across
# makers' data, and a hub that loses more than half of each turn is broken, not lossy.
BEND_BOUND_DEG, BEND_PRIOR_DEG = 25.0, 20.0
LOG_EI_BOUND, LOG_EI_PRIOR = math.log(2.5), math.log(2.0)
HUB_LOSS_BOUND, HUB_LOSS_PRIOR = 0.6, 0.5
MAX_EVALUATIONS = 60
# Fewer found frames than this tell too little about the tools: no fit.
MIN_FRAMES = 3


@dataclasses.dataclass
class ToolParameters:
    ei_scale: list  # per tool, relative to tool 0 (held at 1)
    bend_deg: list  # added to each pre-bent section of each tool
    hub_loss: float = 0.0

    @classmethod
    def nominal(cls, num_tools: int) -> "ToolParameters":
        return cls([1.0] * num_tools, [0.0] * num_tools, 0.0)

    def record(self) -> dict:
        return {"ei_scale": [round(float(s), 4) for s in self.ei_scale],
                "bend_deg": [round(float(b), 3) for b in self.bend_deg],
                "hub_loss": round(float(self.hub_loss), 4)}


def adjusted_tools(tools: Sequence[ToolSpec], ei_scale: Sequence[float],
                   bend_deg: Sequence[float]) -> list:
    """The tools with EI (body, sections, torsion) scaled and pre-bends changed, per tool."""
    out = []
    for tool, scale, bend in zip(tools, ei_scale, bend_deg):
        body = tool.body_bending_stiffness() / MM**2  # N·mm²
        sections = [dataclasses.replace(
            s, bend_angle_deg=s.bend_angle_deg + (bend if s.bend_angle_deg else 0.0),
            bending_stiffness_Nmm2=None if s.bending_stiffness_Nmm2 is None
            else s.bending_stiffness_Nmm2 * scale) for s in tool.tip_sections]
        torsion = None if tool.torsional_stiffness_Nmm2 is None \
            else tool.torsional_stiffness_Nmm2 * scale
        out.append(dataclasses.replace(tool, bending_stiffness_Nmm2=body * scale,
                                       torsional_stiffness_Nmm2=torsion, tip_sections=sections))
    return out


@dataclasses.dataclass
class SeenFrame:
    """One step of the history: what was commanded, and the wire seen in each view (None:
    not found, the step still moved the tools)."""
    commanded_m_rad: np.ndarray
    observations: Optional[list] = None


@dataclasses.dataclass
class ToolFit:
    parameters: ToolParameters
    tools: list
    statics: object
    cost_px: float  # mean image cost of the fitted tools over the frames
    nominal_cost_px: float  # the same for the nominal tools
    start_cost_px: float  # the same for the parameters the search started from
    frames: int
    evaluations: int
    seconds: float
    shapes: list  # the fitted tools' replayed shape at each step of the history

    def record(self) -> dict:
        return {**self.parameters.record(), "cost_px": round(self.cost_px, 3),
                "nominal_cost_px": round(self.nominal_cost_px, 3),
                "start_cost_px": round(self.start_cost_px, 3), "frames": self.frames,
                "evaluations": self.evaluations, "seconds": round(self.seconds, 2)}


class ToolEstimator:
    """Fits the tools' parameters to the frames: `make_statics(tools)` builds the statics of
    candidate tools in the (registered) anatomy, `turned(commanded_rad, hub_loss)` is what
    the tools' rotations become with that hub loss, `carms` the views the frames came from."""

    def __init__(self, tools: Sequence[ToolSpec], make_statics: Callable, turned: Callable,
                 carms: Sequence, rotated: Sequence[int]):
        self.tools = list(tools)
        self.make_statics = make_statics
        self.turned = turned
        self.carms = list(carms)
        self.rotated = list(rotated)
        n = len(self.tools)
        self.bent = [j for j in range(n) if any(s.bend_angle_deg for s in tools[j].tip_sections)]
        self.stiffness = list(range(1, n))
        self.last = ToolParameters.nominal(n)

    def _unpack(self, x, with_hub: bool) -> ToolParameters:
        p = ToolParameters.nominal(len(self.tools))
        k = 0
        for j in self.stiffness:
            p.ei_scale[j] = math.exp(x[k] * LOG_EI_PRIOR)
            k += 1
        for j in self.bent:
            p.bend_deg[j] = x[k] * BEND_PRIOR_DEG
            k += 1
        if with_hub:
            p.hub_loss = x[k] * HUB_LOSS_PRIOR
        return p

    def _pack(self, p: ToolParameters, with_hub: bool) -> np.ndarray:
        x = [math.log(p.ei_scale[j]) / LOG_EI_PRIOR for j in self.stiffness]
        x += [p.bend_deg[j] / BEND_PRIOR_DEG for j in self.bent]
        return np.array(x + ([p.hub_loss / HUB_LOSS_PRIOR] if with_hub else []))

    def replay(self, statics, history: Sequence[SeenFrame], hub_loss: float) -> list:
        """The shape at each step of the history, each a move from the previous (None from
        the step where the statics fails on)."""
        shapes, previous = [], None
        for frame in history:
            segments, commanded = segments_and_rotations(frame.commanded_m_rad, statics.l)
            result = statics.move(previous, segments, list(self.turned(commanded, hub_loss)))
            if not result.success:
                return shapes + [None] * (len(history) - len(shapes))
            shapes.append(result)
            previous = result
        return shapes

    def image_cost_px(self, shapes, history) -> float:
        costs = [views_cost_px(self.carms, shape, frame.observations)
                 if shape is not None else math.inf
                 for shape, frame in zip(shapes, history) if frame.observations]
        return float(np.mean(costs)) if costs else math.inf

    def fit(self, history: Sequence[SeenFrame],
            start: Optional[ToolParameters] = None) -> Optional[ToolFit]:
        """The tools that best explain the frames (None: too few frames to tell), searched
        from `start` (default: the last fit's)."""
        started = time.perf_counter()
        frames = sum(1 for f in history if f.observations)
        if frames < MIN_FRAMES:
            return None
        commanded = np.array([f.commanded_m_rad[1::2] for f in history])
        with_hub = bool(np.any(np.ptp(commanded[:, self.rotated], axis=0) > 1e-9)) \
            if self.rotated else False
        cache = {}

        def evaluate(x):
            key = tuple(np.round(x, 6))
            if key not in cache:
                p = self._unpack(x, with_hub)
                statics = self.make_statics(adjusted_tools(self.tools, p.ei_scale, p.bend_deg))
                shapes = self.replay(statics, history, p.hub_loss)
                prior = float(np.sum(np.asarray(x) ** 2))
                cache[key] = (self.image_cost_px(shapes, history) + prior, shapes, statics, p)
            return cache[key]

        def cost(x):
            value = evaluate(x)[0]
            return value if math.isfinite(value) else 1e6

        nominal_x = self._pack(ToolParameters.nominal(len(self.tools)), with_hub)
        nominal_cost = evaluate(nominal_x)[0]
        start = self._pack(start or self.last, with_hub)
        bounds = [(-LOG_EI_BOUND / LOG_EI_PRIOR, LOG_EI_BOUND / LOG_EI_PRIOR)] * \
            len(self.stiffness) + [(-BEND_BOUND_DEG / BEND_PRIOR_DEG,
                                    BEND_BOUND_DEG / BEND_PRIOR_DEG)] * len(self.bent) + \
            ([(0.0, HUB_LOSS_BOUND / HUB_LOSS_PRIOR)] if with_hub else [])
        start = np.clip(start, [b[0] for b in bounds], [b[1] for b in bounds])
        start_shapes = evaluate(start)[1]
        if len(start):
            optimize.minimize(cost, start, method="Powell", bounds=bounds,
                              options={"xtol": 0.05, "ftol": 1e-3, "maxfev": MAX_EVALUATIONS})
        best = min(cache.values(), key=lambda v: v[0])
        value, shapes, statics, p = best
        self.last = p
        return ToolFit(p, adjusted_tools(self.tools, p.ei_scale, p.bend_deg), statics,
                       self.image_cost_px(shapes, history), nominal_cost,
                       self.image_cost_px(start_shapes, history), frames, len(cache),
                       time.perf_counter() - started, shapes)


def observation_of(tip_px, path_px) -> WireObservation:
    return WireObservation(True, "", np.asarray(tip_px, float), np.asarray(path_px, float))
