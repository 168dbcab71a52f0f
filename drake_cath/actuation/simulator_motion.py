"""The motion side of the SimulatedGrblController (a simulator, not firmware): planner blocks
sized as GRBL 1.1h's `planner.c` (`plan_buffer_line`) sizes them, run as speed ramps along the
path.

GRBL plans a block along its Euclidean length over all axes (a degree counts as a millimetre),
with the block's acceleration and top speed the largest that keeps every axis within its
$12x and $11x (`limit_value_by_axis_maximum`); a G93 feed F means F block lengths per minute.
The simulator runs each block from rest to rest (it does not plan junction speeds across
queued blocks, which GRBL's look-ahead does; a rest-to-rest block is never faster). This is
deliberately not the host's estimate (`gcode.axis_time_s`, per axis): a wrong estimate shows.
"""

import dataclasses
import math

PLANNER_BLOCKS = 15  # BLOCK_BUFFER_SIZE - 1 on an Uno, as `$I` reports ([OPT:...,15,128])
MINIMUM_FEED_RATE = 1.0  # units/min (GRBL's config.h), the slowest block GRBL plans


@dataclasses.dataclass
class Ramp:
    """From speed `v0` to rest after `distance`: accelerate at `accel` up to `rate`, cruise,
    decelerate at `accel` (harder if `v0` cannot stop within `distance` otherwise)."""
    v0: float  # units/s
    rate: float  # units/s
    accel: float  # units/s^2
    distance: float  # units

    def __post_init__(self):
        v0, d = self.v0, max(self.distance, 0.0)
        a = self.accel
        if d <= 0.0:
            self.peak, self.t1, self.t2, self.t3, self.d1, self.d2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            return
        if v0 * v0 > 2.0 * a * d:
            a = self.accel = v0 * v0 / (2.0 * d)
        self.peak = min(max(self.rate, v0), math.sqrt(a * d + 0.5 * v0 * v0))
        self.t1 = (self.peak - v0) / a
        self.d1 = (self.peak ** 2 - v0 * v0) / (2.0 * a)
        self.d2 = max(d - self.d1 - self.peak ** 2 / (2.0 * a), 0.0)
        self.t2 = self.d2 / self.peak if self.peak > 0 else 0.0
        self.t3 = self.peak / a

    @property
    def duration(self) -> float:
        return self.t1 + self.t2 + self.t3

    def at(self, t: float) -> tuple[float, float]:
        """(distance covered, speed) `t` seconds into the ramp."""
        if t >= self.duration:
            return max(self.distance, 0.0), 0.0
        a = self.accel
        if t < self.t1:
            return self.v0 * t + 0.5 * a * t * t, self.v0 + a * t
        if t < self.t1 + self.t2:
            return self.d1 + self.peak * (t - self.t1), self.peak
        tau = t - self.t1 - self.t2
        return (min(self.d1 + self.d2 + self.peak * tau - 0.5 * a * tau * tau, self.distance),
                self.peak - a * tau)


@dataclasses.dataclass
class Block:
    """One planner block: a straight move in machine steps."""
    start: tuple[int, ...]
    target: tuple[int, ...]
    length: float  # units along the path (GRBL's block->millimeters)
    rate: float  # nominal units/s
    accel: float  # units/s^2
    jog: bool = False
    fault: str = ""  # "alarm" | "close": fires halfway through
    done: float = 0.0  # units covered so far

    def steps_at(self, covered: float) -> list[float]:
        fraction = min(covered / self.length, 1.0) if self.length > 0 else 1.0
        return [s + (t - s) * fraction for s, t in zip(self.start, self.target)]

    @property
    def remaining(self) -> float:
        return max(self.length - self.done, 0.0)


def plan_block(start: tuple[int, ...], target: tuple[int, ...], settings: dict[int, float], *,
               feed_per_min: float | None, inverse_time: bool = False) -> Block | None:
    """The block GRBL plans from `start` to `target` (machine steps), or None for a block with
    no steps (GRBL drops it). `feed_per_min` None is a rapid (G0)."""
    n = len(start)
    delta = [(t - s) / float(settings[100 + i]) for i, (s, t) in enumerate(zip(start, target))]
    length = math.sqrt(sum(d * d for d in delta))
    if not any(t != s for s, t in zip(start, target)) or length == 0.0:
        return None
    unit = [abs(d) / length for d in delta]
    accel = min(float(settings[120 + i]) / unit[i] for i in range(n) if unit[i] > 0)
    rapid = min(float(settings[110 + i]) / unit[i] for i in range(n) if unit[i] > 0)
    if feed_per_min is None:
        rate = rapid
    else:
        rate = feed_per_min * length if inverse_time else feed_per_min
    rate = max(min(rate, rapid), MINIMUM_FEED_RATE)
    return Block(start=tuple(start), target=tuple(target), length=length, rate=rate / 60.0,
                 accel=accel)
