"""Plan -> G-code for a robot's boards, with every host-side safety check done before anything
is sent.

Each board's axes are absolute work coordinates relative to the plan's V(0): the operator
zeroes the robot with the tools at V(0) (`G10 L20 P1 X0 Y0 ...` on every board). A plan step
runs as the quasi-static sub-steps the statics solved through (core.substeps: at most one
segment and 10° per tool apart), in the same order; a sub-step is one `G93` inverse-time move
per board that moves, all with the same duration, each followed by `G4 P0`, which GRBL
answers only once its motion has finished. Insertion is δ = M·l; targets are quantised to
whole motor microsteps, so what GRBL runs is exactly what the checks saw.

A plan that records its stages (`steps[].stage_mm`, core.regrip) runs each recorded re-grip
as one move of its own before the step's sub-steps, on the board of that tool's insertion
axis: clamp on, dwell, gripper open, dwell, the stage back (`G1`, `G4 P0`), gripper closed,
dwell, clamp off, dwell. An insertion axis's work position is its stage less its
position_at_start; without re-grips that is the insertion beyond V(0), as before.
"""

import dataclasses
import math

from drake_cath.actuation.grbl_codes import PlanRefused
from drake_cath.core.plan_file import Plan
from drake_cath.core.regrip import derived_stages
from drake_cath.core.robot import INSERTION, ROTATION, Axis, Controller, Robot
from drake_cath.core.substeps import quasi_static_substeps

PREAMBLE = ("G21", "G90", "G93")  # mm, absolute, inverse-time feed
POSTAMBLE = ("G94",)  # back to units/min feed for manual jogging
SYNC = "G4 P0"


@dataclasses.dataclass(frozen=True)
class BoardMove:
    controller: str
    steps: tuple[int, ...]  # target in motor microsteps from V(0), one per axis of the board
    position: tuple[float, ...]  # the quantised target, work coordinates
    delta: tuple[float, ...]  # change from the previous sub-step's target
    lines: tuple[str, ...]  # (G1 ..., G4 P0), a re-grip's lines, or () when it does not move
    # per axis: the degree of freedom beyond V(0) less the work position (a re-grip's shift)
    offsets: tuple[float, ...] = ()

    @property
    def motion_line(self) -> str | None:
        return self.lines[0] if self.lines else None


@dataclasses.dataclass(frozen=True)
class Move:
    """One quasi-static sub-step of a plan step, on every board."""
    index: int  # 1..N in execution order (0 is V(0))
    step: int  # plan step, 1..num_steps
    substep: int  # 1..substeps
    substeps: int
    segments: tuple[int, ...]  # the model's configuration after it, every plan tool
    rotation_deg: tuple[float, ...]
    boards: tuple[BoardMove, ...]  # in the robot's controller order
    inverse_time_per_min: float  # G93 F word; 0 when nothing moves
    duration_s: float  # including acceleration ramps (and a re-grip's dwells)
    regrip_tool: str = ""  # a re-grip of this tool before the step's sub-steps (substep 0)

    def board(self, name: str) -> BoardMove:
        return next(b for b in self.boards if b.controller == name)

    @property
    def label(self) -> str:
        if self.regrip_tool:
            return f"plan step {self.step} (re-grip of {self.regrip_tool})"
        return f"plan step {self.step} (sub-step {self.substep}/{self.substeps})"


@dataclasses.dataclass
class Program:
    robot: Robot
    tool_names: list[str]
    start_insertion_mm: list[float]  # every plan tool's V(0)
    start_rotation_deg: list[float]
    moves: list[Move]
    preamble: tuple[str, ...] = PREAMBLE
    postamble: tuple[str, ...] = POSTAMBLE

    @property
    def num_moves(self) -> int:
        return len(self.moves)

    @property
    def num_steps(self) -> int:
        return self.moves[-1].step if self.moves else 0

    def target(self, index: int) -> dict[str, tuple[float, ...]]:
        """Every board's work position after move `index` (0 is V(0))."""
        if index == 0:
            return {c.name: (0.0,) * len(c.axes) for c in self.robot.controllers}
        return {b.controller: b.position for b in self.moves[index - 1].boards}

    def offsets(self, index: int) -> dict[str, tuple[float, ...]]:
        """Every board's per-axis degree of freedom beyond V(0) less its work position after
        move `index`: nonzero on an insertion axis once it has re-gripped."""
        if index == 0:
            return {c.name: (0.0,) * len(c.axes) for c in self.robot.controllers}
        return {b.controller: b.offsets for b in self.moves[index - 1].boards}

    @property
    def num_regrips(self) -> int:
        return sum(1 for m in self.moves if m.regrip_tool)

    def last_move_of_step(self, step: int) -> int:
        """The index of plan step `step`'s last sub-step (0 for V(0))."""
        return max((m.index for m in self.moves if m.step <= step), default=0)

    def zero_line(self, controller: Controller) -> str:
        return "G10 L20 P1 " + " ".join(f"{a.grbl_axis}0" for a in controller.axes)

    def axis_ranges(self) -> list[tuple[Controller, Axis, float, float]]:
        """(board, axis, lowest, highest) work position over the program; a stage's carriage
        positions are these plus its position_at_start."""
        out = []
        for c in self.robot.controllers:
            for i, a in enumerate(c.axes):
                values = [0.0] + [m.board(c.name).position[i] for m in self.moves]
                out.append((c, a, min(values), max(values)))
        return out

    def duration_s(self, first_move: int = 1) -> float:
        return sum(m.duration_s for m in self.moves[first_move - 1:])

    def allowed_motion_lines(self, controller: str) -> set[str]:
        """Every line the program sends to `controller` in its moves."""
        return {line for m in self.moves for line in m.board(controller).lines}

    def text(self, title: str = "") -> str:
        """A commented G-code listing, every board's lines in the order they are sent (what
        `--dry-run` prints); `[board]` in a comment says which board a line goes to."""
        robot = self.robot
        out = [f"; drake_cath execute {title}".rstrip(),
               f"; robot {robot.name}: {len(robot.controllers)} board(s), positions from V(0) "
               "(mm, deg)"]
        for c in robot.controllers:
            for a in c.axes:
                j = self.tool_names.index(a.tool)
                start = (f"V(0) {self.start_insertion_mm[j]:.3f} mm inserted, carriage at "
                         f"{a.position_at_start:.1f} mm" if a.dof == INSERTION else
                         f"V(0) turned {self.start_rotation_deg[j]:.2f} deg")
                out.append(f"; [{c.name}] {a.grbl_axis} = {a.tool} {a.dof} ({start}; "
                           f"resolution {a.resolution:.7g} {a.unit})")
        for c, a, lo, hi in self.axis_ranges():
            limit = (f"stage {a.position_at_start + lo:.3f}..{a.position_at_start + hi:.3f} of "
                     f"0..{a.travel:.0f} mm" if a.dof == INSERTION
                     else f"{lo:.2f}..{hi:.2f} deg of +/-{a.travel:.0f}")
            out.append(f"; [{c.name}] {a.grbl_axis} range {limit}")
        regrips = f", {self.num_regrips} of them re-grips" if self.num_regrips else ""
        out.append(f"; {self.num_steps} plan steps in {self.num_moves} sub-steps{regrips}, "
                   f"about {self.duration_s():.0f} s; each sub-step finishes on every board "
                   "(G4 P0) before the next starts")
        for c in robot.controllers:
            out += [f"{line} ; [{c.name}]" for line in (*self.preamble, self.zero_line(c))]
        for m in self.moves:
            config = ", ".join(f"{name} M={s} {r:.2f} deg" for name, s, r in
                               zip(self.tool_names, m.segments, m.rotation_deg))
            for b in m.boards:
                for line in b.lines:
                    out.append(f"{line} ; [{b.controller}] {m.label}"
                               + ("" if m.regrip_tool else
                                  f": {config}" if line != SYNC else " done"))
        for c in robot.controllers:
            out += [f"{line} ; [{c.name}]" for line in self.postamble]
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


def build_program(plan: Plan, robot: Robot, *, feeds: dict[str, float] | None = None
                  ) -> Program:
    """The G-code for `plan` on `robot`, or PlanRefused naming the first step that breaks a
    limit. `feeds` overrides the execution feed per kind ({"insertion": mm/min, "rotation":
    deg/min}), within each axis's max feed."""
    names = plan.tool_names
    missing = [t for t in robot.tools() if t not in names]
    if missing:
        raise PlanRefused(f"the robot {robot.name} ({robot.path}) drives {missing}, which the "
                          f"plan's tools {names} do not include; plan for this robot "
                          "(drake-cath plan --robot).")
    axes = robot.axes()
    feed = {}
    for c, a in axes:
        f = (feeds or {}).get(a.dof) or a.feed_per_min
        if not 0 < f <= a.max_feed_per_min:
            raise PlanRefused(f"{a.dof} feed {f}/min for [{c.name}] {a.grbl_axis} is outside "
                              f"0..{a.max_feed_per_min} (max_feed_per_min in {robot.path}); "
                              "choose a lower feed.")
        if f / 60.0 * a.steps_per_unit > c.max_step_rate_hz:
            raise PlanRefused(f"[{c.name}] {a.grbl_axis} feed {f}/min needs "
                              f"{f / 60 * a.steps_per_unit:.0f} step/s, above GRBL's "
                              f"{c.max_step_rate_hz:.0f}; lower it.")
        feed[(c.name, a.grbl_axis)] = f
    _check_undriven_fixed(plan, robot)
    l = plan.segment_length_mm
    for k, step in enumerate(plan.steps):
        for j, name in enumerate(names):
            if abs(step.segments[j] * l - step.insertion_mm[j]) > 1e-6:
                raise PlanRefused(f"plan step {k}: insertion_mm {step.insertion_mm[j]} of tool "
                                  f"'{name}' is not M·l = {step.segments[j]} x {l} mm; the plan "
                                  "file is inconsistent, replan.")
    first = plan.steps[0]
    start_ins = [m * l for m in first.segments]
    start_rot = [float(r) for r in first.rotation_deg]
    stages = _stages(plan, robot)
    segments, rotations_rad = plan.controls()
    previous = {c.name: (0,) * len(c.axes) for c in robot.controllers}
    offsets = {c.name: [0.0] * len(c.axes) for c in robot.controllers}
    moves = []
    for k in range(1, len(plan.steps)):
        step_start = _dof_values(robot, previous, offsets)
        before = [float(r) for r in plan.steps[k - 1].rotation_deg]
        for event in plan.steps[k].regrip or ():
            move = _regrip_move(len(moves) + 1, k, event, plan, robot, previous, offsets,
                                segments[k - 1], before, stages[k - 1])
            moves.append(move)
            previous = {b.controller: b.steps for b in move.boards}
            offsets = {b.controller: list(b.offsets) for b in move.boards}
        substeps = quasi_static_substeps(segments[k - 1], rotations_rad[k - 1], segments[k],
                                         rotations_rad[k])
        for s, (m_s, t_s) in enumerate(substeps, start=1):
            last = s == len(substeps)
            rotation_deg = [float(r) for r in plan.steps[k].rotation_deg] if last else \
                [math.degrees(t) for t in t_s]
            m_s = [int(m) for m in m_s]
            boards = {}
            for c in robot.controllers:
                boards[c.name] = [_quantise(k, c, a, names, m_s, rotation_deg, l, start_ins,
                                            start_rot, robot, offsets[c.name][i])
                                  for i, a in enumerate(c.axes)]
            moves.append(_move(len(moves) + 1, k, s, len(substeps), m_s, rotation_deg, boards,
                               previous, feed, robot, offsets))
            previous = {name: tuple(n for n, _ in targets) for name, targets in boards.items()}
        _check_step_size(k, robot, step_start, _dof_values(robot, previous, offsets))
    return Program(robot=robot, tool_names=list(names), start_insertion_mm=start_ins,
                   start_rotation_deg=start_rot, moves=moves)


def _dof_values(robot: Robot, steps: dict, offsets: dict) -> dict[str, list[float]]:
    """Each axis's degree of freedom beyond V(0): work position plus its re-grip offset."""
    return {c.name: [n / a.steps_per_unit + o for a, n, o in
                     zip(c.axes, steps[c.name], offsets[c.name])] for c in robot.controllers}


def _stages(plan: Plan, robot: Robot) -> list[list]:
    """The plan's recorded stages, checked against its insertions and re-grips, or (a plan
    that records none) the stages that follow the insertions."""
    names = plan.tool_names
    insertions = [s.insertion_mm for s in plan.steps]
    recorded = [s.stage_mm for s in plan.steps]
    if all(r is None for r in recorded):
        if any(s.regrip for s in plan.steps):
            raise PlanRefused("the plan records re-grips but no stage positions (stage_mm); "
                              "the plan file is inconsistent, replan.")
        return derived_stages(robot, names, insertions)
    if any(r is None for r in recorded):
        raise PlanRefused("the plan records stage_mm on some steps only; the plan file is "
                          "inconsistent, replan.")
    derived = derived_stages(robot, names, insertions)
    recorded = [list(r) for r in recorded]
    for j, name in enumerate(names):
        found = robot.insertion_axis(name)
        if found is None:
            continue
        c, a = found
        if all(r[j] is None for r in recorded):  # planned for a robot that did not drive it
            for r, d in zip(recorded, derived):
                r[j] = d[j]
        if any(r[j] is None for r in recorded):
            raise PlanRefused(f"the plan records {name}'s stage on some steps only; the plan "
                              "file is inconsistent, replan.")
        if abs(recorded[0][j] - a.position_at_start) > 1e-6:
            raise PlanRefused(f"the plan starts {name}'s stage at {recorded[0][j]} mm, but "
                              f"[{c.name}] {a.grbl_axis} is zeroed at its position_at_start "
                              f"{a.position_at_start} mm ({robot.path}); replan for this robot.")
    for k in range(1, len(plan.steps)):
        events = {e.get("tool"): e for e in plan.steps[k].regrip or ()}
        unknown = set(events) - set(names)
        if unknown:
            raise PlanRefused(f"plan step {k} re-grips {sorted(unknown)}, not tools of the plan.")
        for j, name in enumerate(names):
            found = robot.insertion_axis(name)
            if found is None:
                continue
            c, a = found
            start = recorded[k - 1][j]
            if name in events:
                e = events[name]
                if a.regrip is None:
                    raise PlanRefused(
                        f"plan step {k} re-grips {name}, but [{c.name}] {a.grbl_axis} has no "
                        f"regrip section in {robot.path}; replan for this robot "
                        "(drake-cath plan --robot).")
                if abs(e["stage_from_mm"] - start) > 1e-6:
                    raise PlanRefused(f"plan step {k}: the re-grip of {name} starts at "
                                      f"{e['stage_from_mm']} mm, the stage is at {start} mm; "
                                      "the plan file is inconsistent, replan.")
                start = e["stage_to_mm"]
            expected = start + insertions[k][j] - insertions[k - 1][j]
            if abs(recorded[k][j] - expected) > 1e-6:
                raise PlanRefused(f"plan step {k}: {name}'s stage_mm {recorded[k][j]} is not "
                                  f"{expected:.6f} (its stage before the step plus the "
                                  "insertion's change); the plan file is inconsistent, replan.")
    return recorded


def _regrip_move(index, k, event, plan: Plan, robot: Robot, previous, offsets, segments,
                 rotation_deg, stages) -> Move:
    """The re-grip of one tool before plan step k: its stage back with the tool held."""
    name = event["tool"]
    c, a = robot.insertion_axis(name)
    r = a.regrip
    i = c.axes.index(a)
    value = event["stage_to_mm"] - a.position_at_start
    n = round(value * a.steps_per_unit)
    stage = a.position_at_start + n / a.steps_per_unit
    if not -1e-9 <= stage <= a.travel + 1e-9:
        raise PlanRefused(f"plan step {k}: the re-grip of {name} puts [{c.name}] "
                          f"{a.grbl_axis}'s carriage at {stage:.3f} mm, outside its "
                          f"0..{a.travel:.0f} mm travel; refused before any motion.")
    distance = abs(n - previous[c.name][i]) / a.steps_per_unit
    feed = r.return_feed_per_min or a.max_feed_per_min
    if feed > a.max_feed_per_min + 1e-9:
        raise PlanRefused(f"plan step {k}: the re-grip of {name} would run [{c.name}] "
                          f"{a.grbl_axis} at {feed}/min, above its max feed; refused.")
    minutes = distance / feed
    inverse_time = (math.floor(1e3 / minutes) / 1e3 if minutes < 1e3 else 1e-3) \
        if minutes > 0 else 0.0
    boards = []
    for b in robot.controllers:
        here = list(previous[b.name])
        shifted = list(offsets[b.name])
        lines = ()
        if b.name == c.name:
            dof = here[i] / a.steps_per_unit + shifted[i]
            here[i] = n
            shifted[i] = dof - n / a.steps_per_unit
            positions = [m / x.steps_per_unit for m, x in zip(here, b.axes)]
            words = " ".join(f"{x.grbl_axis}{format_number(p)}" for x, p in
                             zip(b.axes, positions))
            motion = ((f"G1 {words} F{format_number(inverse_time)}", SYNC) if distance > 0
                      else ())
            settle = r.settle_line()
            lines = (r.clamp_on, settle, r.gripper_open, settle, *motion, r.gripper_close,
                     settle, r.clamp_off, settle)
        positions = tuple(m / x.steps_per_unit for m, x in zip(here, b.axes))
        delta = tuple((m - m0) / x.steps_per_unit for m, m0, x in
                      zip(here, previous[b.name], b.axes))
        boards.append(BoardMove(b.name, tuple(here), positions, delta, lines, tuple(shifted)))
    rate = distance * inverse_time
    duration = 4 * r.settle_s + axis_time_s(distance, max(rate, 1e-9), a.acceleration_per_s2)
    return Move(index, k, 0, 0, tuple(int(m) for m in segments), tuple(rotation_deg),
                tuple(boards), inverse_time, duration, regrip_tool=name)


def _quantise(k, c: Controller, a: Axis, names, segments, rotation_deg, l, start_ins, start_rot,
              robot, offset: float = 0.0) -> tuple[int, float]:
    """(microsteps, position) of axis `a` at a sub-step of plan step k, checked against its
    travel; `offset` is what its re-grips have shifted the stage by."""
    j = names.index(a.tool)
    value = segments[j] * l - start_ins[j] - offset if a.dof == INSERTION else \
        rotation_deg[j] - start_rot[j]
    steps = round(value * a.steps_per_unit)
    position = steps / a.steps_per_unit
    if abs(position - value) > 0.5 * a.resolution + 1e-9:
        raise PlanRefused(f"plan step {k}: [{c.name}] {a.grbl_axis} {position} is not within "
                          f"half a microstep of {value} (internal error).")
    if a.dof == INSERTION:
        stage = a.position_at_start + position
        if not -1e-9 <= stage <= a.travel + 1e-9:
            raise PlanRefused(
                f"plan step {k} puts [{c.name}] {a.grbl_axis}'s carriage ({a.tool} insertion) at "
                f"{stage:.3f} mm (insertion {segments[j] * l:.3f} mm, V(0) at "
                f"{start_ins[j]:.3f} mm with the carriage at {a.position_at_start:.1f} mm"
                + (f", re-grips {-offset:+.3f} mm" if offset else "") +
                f"), outside its 0..{a.travel:.0f} mm travel; refused before any motion. "
                "Replan within the travel, or for a robot that re-grips (a regrip section "
                "on the axis), or change position_at_start.")
    elif abs(position) > a.travel + 1e-9:
        raise PlanRefused(f"plan step {k} turns {a.tool} {position:.2f} deg from V(0), beyond "
                          f"[{c.name}] {a.grbl_axis}'s +/-{a.travel:.0f} deg (travel in "
                          f"{robot.path}); refused.")
    return steps, position


def _move(index, k, s, n, segments, rotation_deg, boards, previous, feed, robot, offsets
          ) -> Move:
    minutes, deltas = 0.0, {}
    for c in robot.controllers:
        deltas[c.name] = tuple((steps - before) / a.steps_per_unit for a, (steps, _), before in
                               zip(c.axes, boards[c.name], previous[c.name]))
        for a, d in zip(c.axes, deltas[c.name]):
            minutes = max(minutes, abs(d) / feed[(c.name, a.grbl_axis)])
    inverse_time, duration = 0.0, 0.0
    if minutes > 0.0:
        # Round the inverse time down: the move gets slightly longer, never faster.
        inverse_time = math.floor(1e3 / minutes) / 1e3 if minutes < 1e3 else 1e-3
    out = []
    for c in robot.controllers:
        targets, delta = boards[c.name], deltas[c.name]
        lines = ()
        if any(d != 0.0 for d in delta):
            for a, d in zip(c.axes, delta):
                rate = abs(d) * inverse_time
                if rate > a.max_feed_per_min + 1e-9:
                    raise PlanRefused(f"plan step {k} would run [{c.name}] {a.grbl_axis} at "
                                      f"{rate:.1f}/min, above its max feed; refused.")
                duration = max(duration, axis_time_s(abs(d), max(rate, 1e-9),
                                                     a.acceleration_per_s2))
            words = " ".join(f"{a.grbl_axis}{format_number(p)}" for a, (_, p) in
                             zip(c.axes, targets))
            lines = (f"G1 {words} F{format_number(inverse_time)}", SYNC)
        out.append(BoardMove(c.name, tuple(n for n, _ in targets),
                             tuple(p for _, p in targets), delta, lines,
                             tuple(offsets[c.name])))
    return Move(index, k, s, n, tuple(segments), tuple(rotation_deg), tuple(out), inverse_time,
                duration)


def _check_step_size(k, robot: Robot, before, after):
    """`before`, `after`: each axis's degree of freedom beyond V(0) (re-grips do not count)."""
    for c in robot.controllers:
        for a, b0, b1 in zip(c.axes, before[c.name], after[c.name]):
            jump = b1 - b0
            if abs(jump) > a.max_step + 1e-9:
                raise PlanRefused(f"plan step {k} moves {a.tool} {a.dof} by {jump:+.3f} "
                                  f"{a.unit}, more than the {a.max_step} {a.unit} allowed per "
                                  f"step ([{c.name}] {a.grbl_axis} max_step in {robot.path}); "
                                  "refine the plan.")


def _check_undriven_fixed(plan: Plan, robot: Robot):
    first = plan.steps[0]
    for k, step in enumerate(plan.steps):
        for j, name in enumerate(plan.tool_names):
            for dof, was, now in ((INSERTION, first.segments[j], step.segments[j]),
                                  (ROTATION, first.rotation_deg[j], step.rotation_deg[j])):
                if robot.drives(name, dof) or abs(now - was) <= 1e-9:
                    continue
                unit = "segments" if dof == INSERTION else "deg"
                raise PlanRefused(
                    f"plan step {k} moves the {dof} of tool {j + 1} '{name}' ({was} -> {now} "
                    f"{unit}), which the robot {robot.name} does not drive; plan for this "
                    f"robot: put `robot: {robot.path}` in the scenario, or run drake-cath plan "
                    f"--scenario SCENARIO --robot {robot.path} --out DIR.")
