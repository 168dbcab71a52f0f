"""PlanSource: the planner-driven source of the tools' configuration V(t), and the Schedule
(one configuration per plan step) that it plays."""

import dataclasses
import math
from typing import Callable, Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_cath.core.errors import PlanningError
from drake_cath.core.plan_file import Plan
from drake_cath.core.units import MM

# Step boundaries are k·T in floating point; this keeps t = k·T from rounding down to k - 1.
_TIME_EPSILON = 1e-9


@dataclasses.dataclass(frozen=True)
class Schedule:
    """The sequence the source plays: one row per step."""
    configurations_m_rad: np.ndarray  # (num_steps, 2·num_tools)
    tips_W_m: Optional[np.ndarray] = None  # (num_steps, 3) planned tip per step, if known
    replans: int = 0
    holds: int = 0  # steps repeated because the tip estimate was missing (NaN)

    @property
    def num_steps(self) -> int:
        return len(self.configurations_m_rad)


@dataclasses.dataclass(frozen=True)
class ReplanRequest:
    time_s: float
    step: int
    configuration_m_rad: np.ndarray
    planned_tip_W_m: np.ndarray
    tip_estimate_W_m: np.ndarray
    reason: str = ""  # why: the tip's distance from the planned one, or another branch
    estimate: object = None  # what the optional `estimate` input held (e.g. the shape)


def plan_schedule(plan: Plan) -> Schedule:
    """The plan's steps as SI configurations (δ = M·l, θ in rad) and planned tips (m)."""
    return Schedule(plan.configurations_m_rad(), plan.tips_m())


class PlanSource(LeafSystem):
    """Plays a Schedule with piecewise constant outputs: plan step k is held on
    [k·T, (k+1)·T), T = `step_duration_s`, and the last step is held forever.

    .. pydrake_system::

        name: PlanSource
        input_ports:
        - tip_estimate_W_m (optional)
        - estimate (optional)
        output_ports:
        - configuration_m_rad
        - plan_step
        - planned_configurations_m_rad

    `configuration_m_rad` is [insertion_1 (m), rotation_1 (rad), insertion_2, ...], innermost
    tool first, insertion δ_j = M_j·l; `plan_step` a 1-vector, the index k of the current step;
    `planned_configurations_m_rad` (abstract, an array of one such row per step) the whole
    sequence being played, from V(0), replans spliced in (what a StepperDriver checks).

    Replanning hook (for a later fluoroscopy loop): `tip_estimate_W_m` takes a measured tip
    position. When it is connected and a `replanner` callable is given, the source compares
    the estimate with the step's planned tip once per step, half a step after the step starts
    (when the quasi-static shape has settled and an image of it exists). If they differ by more
    than `replan_threshold_m`, it calls `replanner(ReplanRequest)`; the callable returns a new
    `Schedule` starting at the current configuration (its row 0), or None to keep the plan. The
    source splices it in after the current step, so `plan_step` keeps counting forward in time
    over the sequence actually executed; `schedule(context)` returns that sequence. The
    schedule lives in the context's abstract state, so a replanned run does not alter the
    system and a new context replays the original plan.

    Closing the loop: `branch_of` (a point -> branch name) replans too when the estimate is in
    another branch than the planned tip; the optional abstract input `estimate` is handed to
    the replanner in the request. A NaN estimate (the wire not found in the frame) holds the
    step: the current row is repeated once more (`Schedule.holds` counts them), nothing is
    guessed and nothing replanned.
    """

    def __init__(self, schedule: Schedule, step_duration_s: float,
                 replanner: Optional[Callable[[ReplanRequest], Optional[Schedule]]] = None,
                 replan_threshold_m: float = 2.0 * MM,
                 branch_of: Optional[Callable[[np.ndarray], str]] = None):
        super().__init__()
        configurations = np.asarray(schedule.configurations_m_rad, float)
        if configurations.ndim != 2 or configurations.shape[0] == 0 \
                or configurations.shape[1] % 2:
            raise PlanningError("PlanSource needs at least one step of [insertion, rotation] "
                                "per tool; the plan has no usable steps.")
        if not step_duration_s > 0:
            raise PlanningError(f"step duration must be positive, got {step_duration_s} s.")
        if replanner is not None and schedule.tips_W_m is None:
            raise PlanningError("replanning compares the tip estimate with the planned tips; "
                                "give the Schedule its tips_W_m.")
        self.step_duration_s = float(step_duration_s)
        self.num_tools = configurations.shape[1] // 2
        self._initial_schedule = schedule
        self._replanner = replanner
        self._replan_threshold_m = float(replan_threshold_m)
        self._branch_of = branch_of

        self._schedule_index = self.DeclareAbstractState(AbstractValue.Make(schedule))
        depends_on = {self.time_ticket(), self.abstract_state_ticket(self._schedule_index)}
        self.DeclareVectorOutputPort("configuration_m_rad", 2 * self.num_tools,
                                     self._calc_configuration, prerequisites_of_calc=depends_on)
        self.DeclareVectorOutputPort("plan_step", 1, self._calc_plan_step,
                                     prerequisites_of_calc=depends_on)
        self.DeclareAbstractOutputPort(
            "planned_configurations_m_rad", lambda: AbstractValue.Make(configurations),
            lambda context, out: out.set_value(self.schedule(context).configurations_m_rad),
            prerequisites_of_calc={self.abstract_state_ticket(self._schedule_index)})
        self._tip_estimate_port = self.DeclareVectorInputPort("tip_estimate_W_m", 3)
        self._estimate_port = self.DeclareAbstractInputPort("estimate",
                                                            AbstractValue.Make(object()))
        if replanner is not None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(
                self.step_duration_s, 0.5 * self.step_duration_s, self._check_tip_estimate)

    @classmethod
    def from_plan(cls, plan: Plan, step_duration_s: float, **kwargs) -> "PlanSource":
        return cls(plan_schedule(plan), step_duration_s, **kwargs)

    def set_schedule(self, context, schedule: Schedule):
        """Replaces the schedule in this system's (sub)context (e.g. the plan made in the
        registered anatomy before the run starts)."""
        context.get_mutable_abstract_state(self._schedule_index).set_value(schedule)

    # -- queries --------------------------------------------------------------------------
    def schedule(self, context) -> Schedule:
        return context.get_abstract_state(self._schedule_index).get_value()

    def step_at(self, context) -> int:
        k = int(math.floor(context.get_time() / self.step_duration_s + _TIME_EPSILON))
        return min(max(k, 0), self.schedule(context).num_steps - 1)

    def duration_s(self, context=None) -> float:
        """Time to play every step once, each for one step duration."""
        schedule = self.schedule(context) if context is not None else self._initial_schedule
        return schedule.num_steps * self.step_duration_s

    # -- outputs --------------------------------------------------------------------------
    def _calc_configuration(self, context, output):
        output.SetFromVector(self.schedule(context).configurations_m_rad[self.step_at(context)])

    def _calc_plan_step(self, context, output):
        output.SetFromVector([float(self.step_at(context))])

    # -- replanning -----------------------------------------------------------------------
    def _check_tip_estimate(self, context, state):
        if not self._tip_estimate_port.HasValue(context):
            return
        schedule = self.schedule(context)
        k = self.step_at(context)
        estimate = np.asarray(self._tip_estimate_port.Eval(context), float)
        planned = schedule.tips_W_m[k]
        if not np.all(np.isfinite(estimate)):
            held = Schedule(np.insert(schedule.configurations_m_rad, k + 1,
                                      schedule.configurations_m_rad[k], axis=0),
                            np.insert(schedule.tips_W_m, k + 1, planned, axis=0),
                            schedule.replans, schedule.holds + 1)
            state.get_mutable_abstract_state(self._schedule_index).set_value(held)
            return
        distance = float(np.linalg.norm(estimate - planned))
        reason = ""
        if distance > self._replan_threshold_m:
            reason = f"tip {distance / MM:.2f} mm from the planned one"
        elif self._branch_of is not None:
            seen, expected = self._branch_of(estimate), self._branch_of(planned)
            if seen != expected:
                reason = f"tip in {seen}, the plan's in {expected}"
        if not reason:
            return
        extra = self._estimate_port.Eval(context) if self._estimate_port.HasValue(context) \
            else None
        request = ReplanRequest(context.get_time(), k, schedule.configurations_m_rad[k].copy(),
                                planned.copy(), estimate, reason, extra)
        new = self._replanner(request)
        if new is None:
            return
        new_rows = np.asarray(new.configurations_m_rad, float)
        if new.tips_W_m is None or len(new.tips_W_m) != len(new_rows):
            raise PlanningError("the replanner must return a Schedule with one planned tip per "
                                "step (tips_W_m), so later estimates can be checked against it.")
        if new_rows.shape[1:] != (2 * self.num_tools,) or not np.allclose(
                new_rows[0], request.configuration_m_rad, rtol=0.0, atol=1e-12):
            raise PlanningError("the replanner must return a Schedule whose first row is the "
                                "current configuration (the plan continues from where the tools "
                                "are).")
        tips = np.vstack([schedule.tips_W_m[:k + 1], np.asarray(new.tips_W_m, float)[1:]])
        spliced = Schedule(np.vstack([schedule.configurations_m_rad[:k + 1], new_rows[1:]]),
                           tips, schedule.replans + 1, schedule.holds)
        state.get_mutable_abstract_state(self._schedule_index).set_value(spliced)
