"""The estimator's numeric core: from a live frame and the commanded configuration to the
tools' estimated configuration and 3D tip, or a held frame (the wire not found: no guess).

The model is the nominal tools in the registered anatomy; the guess at each frame is the
previous estimate moved by the command's change since it (the commanded configuration at the
first frame), and lift.lift searches the rotations from there.

When even the best model shape leaves the observed far end more than MISMATCH_PX away, the
model cannot explain the frame (the real tools are not the model's): the estimate says so,
and its tip is then the observed far end itself, lifted to the depth of the model's (a
single plane measures the other two coordinates), rather than the model's wrong tip. With
two views (biplane) the observed far end is triangulated instead: the midpoint of the
shortest segment between the two pixels' rays, which needs no model depth.
"""

import dataclasses
import time
from typing import Optional

import numpy as np

from drake_cath.core.configuration import configuration_m_rad, segments_and_rotations
from drake_cath.imaging.carm import CArm
from drake_cath.imaging.lift import lift
from drake_cath.imaging.segment import find_wire
from drake_cath.statics.problem import StaticsResult

MISMATCH_PX = 6.0


@dataclasses.dataclass
class Estimate:
    found: bool
    reason: str = ""
    segments: Optional[list] = None
    rotations_rad: Optional[list] = None
    commanded_m_rad: Optional[np.ndarray] = None
    shape: Optional[StaticsResult] = None
    tip_px: Optional[np.ndarray] = None  # the observed far end (col, row)
    path_px: Optional[np.ndarray] = None
    cost_px: float = float("nan")
    seconds: float = 0.0
    mismatch_px: float = 0.0  # the model's far end from the observed one
    observed_tip_W: Optional[np.ndarray] = None  # the observed far end at the model's depth
    observations: Optional[list] = None  # the wire in each view (biplane: two)

    @property
    def model_mismatch(self) -> bool:
        return self.found and self.mismatch_px > MISMATCH_PX

    @property
    def tip_W(self) -> np.ndarray:
        if not self.found:
            return np.full(3, np.nan)
        return self.observed_tip_W if self.model_mismatch else self.shape.p_tip_W

    def configuration_m_rad(self, segment_length_m: float) -> np.ndarray:
        if not self.found:
            return np.full(len(self.commanded_m_rad), np.nan)
        return configuration_m_rad(self.segments, self.rotations_rad, segment_length_m)


def triangulate(carms, pixels) -> np.ndarray:
    """The point nearest to every view's ray through its pixel (least squares)."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for carm, pixel in zip(carms, pixels):
        w = carm.back_project(pixel, carm.sid)[0] - carm.source_W
        w /= np.linalg.norm(w)
        P = np.eye(3) - np.outer(w, w)
        A += P
        b += P @ carm.source_W
    return np.linalg.solve(A, b)


class WireEstimator:
    """`carm`: one C-arm, or a list of them (biplane: the frames come as a list too)."""

    def __init__(self, carm, statics, rotated: list):
        self.carms = [carm] if isinstance(carm, CArm) else list(carm)
        self.carm = self.carms[0]
        self.statics = statics  # the model: replaced when the anatomy is registered again
        self.rotated = list(rotated)
        self.base_px = [c.project(statics.p_WB)[0][0] for c in self.carms]

    def estimate(self, log_attenuation, commanded_m_rad,
                 previous: Optional[Estimate]) -> Estimate:
        """`log_attenuation`: the live frame, or a list of one per C-arm."""
        started = time.perf_counter()
        commanded = np.asarray(commanded_m_rad, float)
        segments, _ = segments_and_rotations(commanded, self.statics.l)
        frames = [log_attenuation] if isinstance(log_attenuation, np.ndarray) \
            else list(log_attenuation)
        views = [find_wire(f, base) for f, base in zip(frames, self.base_px)]
        observation = next((v for v in views if not v.found), views[0])
        if not observation.found:
            return Estimate(False, observation.reason, commanded_m_rad=commanded,
                            seconds=time.perf_counter() - started)
        if previous is not None and previous.found:
            change = commanded[1::2] - previous.commanded_m_rad[1::2]
            guess = np.asarray(previous.rotations_rad) + change
            warm = previous.shape
        else:
            guess, warm = commanded[1::2], None
        lifted = lift(self.statics, self.carms, views, warm, segments, guess, self.rotated)
        if lifted is None:
            return Estimate(False, "no model configuration near the command solves",
                            commanded_m_rad=commanded, tip_px=observation.tip_px,
                            seconds=time.perf_counter() - started)
        far_end = lifted.result.p_W[max(lifted.segments)]
        mismatch = max(float(np.linalg.norm(c.project(far_end)[0][0] - v.tip_px))
                       for c, v in zip(self.carms, views))
        if len(views) > 1:
            observed = triangulate(self.carms, [v.tip_px for v in views])
        else:
            observed = self.carm.back_project(observation.tip_px,
                                              self.carm.project(far_end)[1])[0]
        return Estimate(True, "", lifted.segments, lifted.rotations_rad, commanded,
                        lifted.result, observation.tip_px, observation.path_px,
                        lifted.cost_px, time.perf_counter() - started, mismatch, observed,
                        views)
