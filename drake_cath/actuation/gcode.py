"""Plan -> G-code for the actuator, with every host-side safety check done before anything is sent.

X is the actuated tool's insertion and Y its rotation, both absolute work coordinates
relative to the plan's V(0): the operator zeroes the robot with the tool at V(0)
(`G10 L20 P1 X0 Y0`). Insertion is δ = M·l from each step's segment count and the plan's
`segment_length_mm`. Targets are quantised to whole motor microsteps, so what GRBL runs is
exactly what the checks saw. Each plan step is one bounded `G93` inverse-time move (X and
Y together, finishing in a known time) followed by `G4 P0`, which GRBL answers only once the
motion has finished.
"""

import dataclasses
import math

from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.actuation.mechanism import Mechanism
from drake_cath.core.plan_file import Plan

PREAMBLE = ("G21", "G90", "G93")  # mm, absolute, inverse-time feed
POSTAMBLE = ("G94",)  # back to units/min feed for manual jogging
SYNC = "G4 P0"


@dataclasses.dataclass(frozen=True)
class StepMove:
    step: int  # plan step index, 1..N (step 0 is V(0))
    segments: int  # M of the actuated tool
    plan_insertion_mm: float  # δ = M·l
    plan_rotation_deg: float
    x_steps: int  # target in motor microsteps from V(0)
    y_steps: int
    x_mm: float  # quantised targets, work coordinates
    y_deg: float
    dx_mm: float  # change from the previous step's target
    dy_deg: float
    inverse_time_per_min: float  # G93 F word; 0 when the step does not move
    duration_s: float  # including acceleration ramps
    lines: tuple[str, ...]

    @property
    def motion_line(self) -> str | None:
        return self.lines[0] if len(self.lines) > 1 else None


@dataclasses.dataclass
class Program:
    mechanism: Mechanism
    tool_index: int
    tool_name: str
    start_insertion_mm: float
    start_rotation_deg: float
    moves: list[StepMove]
    preamble: tuple[str, ...] = PREAMBLE
    postamble: tuple[str, ...] = POSTAMBLE

    @property
    def num_steps(self) -> int:
        return len(self.moves)

    def target(self, step: int) -> tuple[float, float]:
        """(x mm, y deg) work position after plan step `step` (0 is V(0))."""
        if step == 0:
            return 0.0, 0.0
        move = self.moves[step - 1]
        return move.x_mm, move.y_deg

    def stage_range_mm(self) -> tuple[float, float]:
        x0 = self.mechanism.insertion.stage_position_at_start_mm
        xs = [0.0] + [m.x_mm for m in self.moves]
        return x0 + min(xs), x0 + max(xs)

    def rotation_range_deg(self) -> tuple[float, float]:
        ys = [0.0] + [m.y_deg for m in self.moves]
        return min(ys), max(ys)

    def duration_s(self, first_step: int = 1) -> float:
        return sum(m.duration_s for m in self.moves[first_step - 1:])

    def allowed_motion_lines(self) -> set[str]:
        return {m.motion_line for m in self.moves if m.motion_line}

    def text(self, title: str = "") -> str:
        """A commented G-code program (what `--dry-run` prints)."""
        mech, ins, rot = self.mechanism, self.mechanism.insertion, self.mechanism.rotation
        final_x, final_y = self.target(self.num_steps)
        last = self.moves[-1] if self.moves else None
        plan_x = last.plan_insertion_mm - self.start_insertion_mm if last else 0.0
        plan_y = last.plan_rotation_deg - self.start_rotation_deg if last else 0.0
        lo, hi = self.stage_range_mm()
        out = [f"; drake_cath execute {title}".rstrip(),
               f"; mechanism {mech.name}: X = insertion of tool {self.tool_index + 1} "
               f"'{self.tool_name}' from V(0) in mm, Y = its rotation from V(0) in degrees",
               f"; zero at V(0): insertion {self.start_insertion_mm:.3f} mm, rotation "
               f"{self.start_rotation_deg:.2f} deg, carriage at "
               f"{ins.stage_position_at_start_mm:.1f} mm (the executor then sends "
               "G10 L20 P1 X0 Y0)",
               f"; resolution X {ins.resolution_mm:.7f} mm, Y {rot.resolution_deg:.4f} deg; "
               f"stage travel used {lo:.3f}..{hi:.3f} of 0..{ins.stage_travel_mm:.0f} mm",
               f"; totals: X {final_x:.4f} mm (plan {plan_x:.4f}), Y {final_y:.3f} deg (plan "
               f"{plan_y:.3f}); {self.num_steps} steps, about {self.duration_s():.0f} s"]
        out += list(self.preamble)
        for m in self.moves:
            note = (f"step {m.step}: M={m.segments}, insertion {m.plan_insertion_mm:.3f} mm, "
                    f"rotation {m.plan_rotation_deg:.2f} deg")
            for line in m.lines:
                out.append(f"{line} ; {note}" if line != SYNC else f"{line} ; step {m.step} done")
        out += list(self.postamble)
        return "\n".join(out) + "\n"


def format_number(value: float) -> str:
    text = f"{value:.7f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def axis_time_s(distance: float, feed_per_min: float, acceleration_per_s2: float) -> float:
    """Trapezoidal (or triangular) profile from rest to rest."""
    if distance == 0.0:
        return 0.0
    v = feed_per_min / 60.0
    if distance >= v * v / acceleration_per_s2:
        return distance / v + v / acceleration_per_s2
    return 2.0 * math.sqrt(distance / acceleration_per_s2)


def build_program(plan: Plan, mechanism: Mechanism, *, insertion_feed_mm_min: float | None = None,
                  rotation_feed_deg_min: float | None = None) -> Program:
    """The G-code for `plan`, or PlanRefused naming the first step that breaks a limit."""
    ins, rot = mechanism.insertion, mechanism.rotation
    feed_x = ins.feed_mm_min if insertion_feed_mm_min is None else insertion_feed_mm_min
    feed_y = rot.feed_deg_min if rotation_feed_deg_min is None else rotation_feed_deg_min
    if not 0 < feed_x <= ins.max_feed_mm_min:
        raise PlanRefused(f"insertion feed {feed_x} mm/min is outside 0..{ins.max_feed_mm_min} "
                          f"mm/min (max_feed_mm_min in {mechanism.path}); choose a lower feed.")
    if not 0 < feed_y <= rot.max_feed_deg_min:
        raise PlanRefused(f"rotation feed {feed_y} deg/min is outside 0..{rot.max_feed_deg_min} "
                          f"deg/min (max_feed_deg_min in {mechanism.path}); choose a lower feed.")
    for axis, feed, steps_per_unit in (("X", feed_x, ins.steps_per_mm),
                                       ("Y", feed_y, rot.steps_per_deg)):
        if feed / 60.0 * steps_per_unit > mechanism.max_step_rate_hz:
            raise PlanRefused(f"{axis} feed {feed}/min needs {feed / 60 * steps_per_unit:.0f} "
                              f"step/s, above GRBL's {mechanism.max_step_rate_hz:.0f}; lower it.")
    tool = mechanism.actuated_tool_index
    names = plan.tool_names
    if not 0 <= tool < len(names):
        raise PlanRefused(f"the mechanism drives plan tool {tool + 1} but the plan has "
                          f"{len(names)} tool(s) {names}; fix actuated_tool_index in "
                          f"{mechanism.path}.")
    _check_unactuated_tools_fixed(plan, tool)
    l = plan.segment_length_mm
    first = plan.steps[0]
    start_ins = first.segments[tool] * l
    start_rot = float(first.rotation_deg[tool])
    moves, prev_x, prev_y = [], 0, 0
    for k, step in enumerate(plan.steps):
        segments = int(step.segments[tool])
        insertion = segments * l
        if abs(insertion - step.insertion_mm[tool]) > 1e-6:
            raise PlanRefused(f"plan step {k}: insertion_mm {step.insertion_mm[tool]} of tool "
                              f"'{names[tool]}' is not M·l = {segments} x {l} = {insertion} mm; "
                              "the plan file is inconsistent, replan.")
        x_steps = round((insertion - start_ins) * ins.steps_per_mm)
        y_steps = round((step.rotation_deg[tool] - start_rot) * rot.steps_per_deg)
        x_mm, y_deg = x_steps / ins.steps_per_mm, y_steps / rot.steps_per_deg
        _check_quantisation(k, x_mm, insertion - start_ins, ins.resolution_mm, "X", "mm")
        _check_quantisation(k, y_deg, step.rotation_deg[tool] - start_rot, rot.resolution_deg,
                            "Y", "deg")
        stage = ins.stage_position_at_start_mm + x_mm
        if not -1e-9 <= stage <= ins.stage_travel_mm + 1e-9:
            raise PlanRefused(
                f"plan step {k} puts the stage carriage at {stage:.3f} mm (insertion "
                f"{insertion:.3f} mm = {segments} x {l} mm, V(0) at {start_ins:.3f} mm with the "
                f"carriage at {ins.stage_position_at_start_mm:.1f} mm), outside its "
                f"0..{ins.stage_travel_mm:.0f} mm travel; refused before any motion. Replan "
                "within the travel or change stage_position_at_start_mm.")
        if abs(y_deg) > rot.rotation_limit_deg + 1e-9:
            raise PlanRefused(f"plan step {k} rotates tool '{names[tool]}' {y_deg:.2f} deg from "
                              f"V(0), beyond the +/-{rot.rotation_limit_deg:.0f} deg limit "
                              f"(rotation_limit_deg in {mechanism.path}); refused.")
        if k == 0:
            continue
        dx, dy = x_mm - prev_x / ins.steps_per_mm, y_deg - prev_y / rot.steps_per_deg
        if abs(dx) > ins.max_step_mm + 1e-9 or abs(dy) > rot.max_step_deg + 1e-9:
            raise PlanRefused(f"plan step {k} jumps {dx:+.3f} mm / {dy:+.2f} deg, more than the "
                              f"{ins.max_step_mm} mm / {rot.max_step_deg} deg allowed per step "
                              f"(max_step_* in {mechanism.path}); refine the plan.")
        moves.append(_step_move(k, segments, insertion, float(step.rotation_deg[tool]), x_steps,
                                y_steps, x_mm, y_deg, dx, dy, feed_x, feed_y, mechanism))
        prev_x, prev_y = x_steps, y_steps
    return Program(mechanism=mechanism, tool_index=tool, tool_name=names[tool],
                   start_insertion_mm=start_ins, start_rotation_deg=start_rot, moves=moves)


def _step_move(k, segments, insertion, rotation, x_steps, y_steps, x_mm, y_deg, dx, dy,
               feed_x, feed_y, mechanism) -> StepMove:
    ins, rot = mechanism.insertion, mechanism.rotation
    if dx == 0.0 and dy == 0.0:
        return StepMove(k, segments, insertion, rotation, x_steps, y_steps, x_mm, y_deg, 0.0,
                        0.0, 0.0, 0.0, (SYNC,))
    minutes = max(abs(dx) / feed_x, abs(dy) / feed_y)
    # Round the inverse time down: the move gets slightly longer, never faster.
    inverse_time = math.floor(1e3 / minutes) / 1e3 if minutes < 1e3 else 1e-3
    rate_x, rate_y = abs(dx) * inverse_time, abs(dy) * inverse_time
    if rate_x > ins.max_feed_mm_min + 1e-9 or rate_y > rot.max_feed_deg_min + 1e-9:
        raise PlanRefused(f"plan step {k} would run at {rate_x:.1f} mm/min, {rate_y:.1f} "
                          "deg/min, above the mechanism's max feeds; refused.")
    duration = max(axis_time_s(abs(dx), max(rate_x, 1e-9), ins.acceleration_mm_s2),
                   axis_time_s(abs(dy), max(rate_y, 1e-9), rot.acceleration_deg_s2))
    line = f"G1 X{format_number(x_mm)} Y{format_number(y_deg)} F{format_number(inverse_time)}"
    return StepMove(k, segments, insertion, rotation, x_steps, y_steps, x_mm, y_deg, dx, dy,
                    inverse_time, duration, (line, SYNC))


def _check_unactuated_tools_fixed(plan: Plan, tool: int):
    first = plan.steps[0]
    for k, step in enumerate(plan.steps):
        for j, name in enumerate(plan.tool_names):
            if j == tool:
                continue
            if (step.segments[j] != first.segments[j]
                    or abs(step.rotation_deg[j] - first.rotation_deg[j]) > 1e-9):
                raise PlanRefused(
                    f"plan step {k} moves tool {j + 1} '{name}' (segments {first.segments[j]} -> "
                    f"{step.segments[j]}, rotation {first.rotation_deg[j]} -> "
                    f"{step.rotation_deg[j]} deg), but this robot drives only tool {tool + 1} "
                    f"'{plan.tool_names[tool]}'; replan with '{name}' held fixed.")


def _check_quantisation(k, quantised, wanted, resolution, axis, unit):
    if abs(quantised - wanted) > 0.5 * resolution + 1e-9:
        raise PlanRefused(f"plan step {k}: {axis} {quantised} {unit} is not within half a "
                          f"microstep of the plan's {wanted} {unit} (internal error).")
