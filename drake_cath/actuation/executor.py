"""Runs a checked G-code Program on a robot's connected GRBL boards: settings check, zeroing or
resuming, one quasi-static sub-step at a time on every board, and a safe stop of every board
on any fault.

A sub-step's lines go to every board that moves in it, then each board's `G4 P0` is awaited
together; the next sub-step starts only when every board has answered (its motion finished,
Idle), so the boards follow the modelled path and not another between the same end points.

Safe stop: `!` feed hold on every board, wait for each to stop (Hold:0), then 0x18 soft reset
on every board to flush anything buffered. GRBL 1.1 keeps its step count across a reset made
in Hold:0, so the position stays known; a reset while still moving raises ALARM:3 and the
position is lost. Only lines of the Program are ever sent (plus `$`/`G10 L20` bookkeeping,
never motion).
"""

import contextlib
import dataclasses
import signal
import threading
import time
from typing import Callable

from drake_cath.actuation.gcode import POSTAMBLE, PREAMBLE, SYNC, Move, Program
from drake_cath.actuation.grbl_client import GrblClient, GrblStatus
from drake_cath.actuation.grbl_codes import (ExecutionInterrupted, GrblAlarm, GrblPortLost,
                                             GrblTimeout, PlanRefused, alarm_meaning)
from drake_cath.actuation.grbl_settings import (controller_settings, format_setting,
                                                settings_mismatches)
from drake_cath.actuation.run_log import ResumeState, RunLog
from drake_cath.actuation.session import DEFAULT_ACK_MARGIN_S
from drake_cath.core.errors import ActuationError

REPORT_PRECISION = 1e-3  # GRBL reports positions with 3 decimals
Confirm = Callable[[str], bool]


@dataclasses.dataclass
class StopReport:
    reason: str
    position_known: bool
    wpos: dict[str, tuple[float, ...] | None]  # per board; None where unknown
    states: dict[str, str]


class PlanRun:
    """One execution session of `program` over one client per board, logged to `log`."""

    def __init__(self, program: Program, clients: dict[str, GrblClient], log: RunLog, *,
                 character_counting: bool = False, poll_status_s: float = 0.2,
                 ack_margin_s: float = DEFAULT_ACK_MARGIN_S, on_move: Callable | None = None,
                 on_status: Callable | None = None):
        self.program, self.clients, self.log = program, clients, log
        self.robot = program.robot
        self.character_counting = character_counting
        self.poll_status_s = poll_status_s
        self.ack_margin_s = ack_margin_s
        self.on_move = on_move or (lambda move, statuses: None)
        self.on_status = on_status or (lambda board, status: None)
        self.tolerance = {c.name: tuple(0.5 * REPORT_PRECISION + 0.5 * a.resolution
                                        for a in c.axes) for c in self.robot.controllers}
        self.last_done_move = 0
        self._allowed = {c.name: program.allowed_motion_lines(c.name) | set(PREAMBLE)
                         | set(POSTAMBLE) | {SYNC} for c in self.robot.controllers}
        self._move: Move | None = None
        self.wpos: dict[str, list[float]] = {}  # every board's, after the last finished move
        self.final_wpos: dict[str, list[float]] = {}  # every board's, once the plan finished

    def _boards(self):
        return [(c, self.clients[c.name]) for c in self.robot.controllers]

    def _wpos(self, client: GrblClient, status: GrblStatus, controller) -> tuple[float, ...]:
        return client.work_position(status)[:len(controller.axes)]

    # -- before any motion ----------------------------------------------------------------
    def settings_mismatches(self) -> dict[str, list]:
        return {c.name: settings_mismatches(controller_settings(self.robot, c),
                                            client.read_settings())
                for c, client in self._boards()}

    def require_settings(self):
        for name, mismatches in self.settings_mismatches().items():
            if mismatches:
                listed = ", ".join(f"${n}={'absent' if a is None else a} (want "
                                   f"{format_setting(w)})" for n, w, a in mismatches)
                controller = next(c for c in self.robot.controllers if c.name == name)
                raise PlanRefused(f"board '{name}': the controller's settings differ from "
                                  f"{self.robot.settings_path(controller)}: {listed}; nothing "
                                  "was moved. Write them with --apply-settings.")

    def prepare(self, resume: ResumeState | None, rezeroed: bool, confirm: Confirm) -> int:
        """Sets or checks every board's work origin; returns the first move to execute."""
        p = self.program
        self._refuse_if_moving_at_connect(resume)
        statuses = {}
        for c, client in self._boards():
            statuses[c.name] = client.status()
            if statuses[c.name].state not in ("Idle", "Alarm"):
                raise PlanRefused(f"board '{c.name}' is in state {statuses[c.name].state}, not "
                                  "Idle: something else may be driving it. Stop it (reset or "
                                  "power-cycle) first; nothing was sent.")
        v0 = "; ".join(f"{name} inserted {ins:.3f} mm and turned {rot:.2f} deg from its bend "
                       "reference" for name, ins, rot in
                       zip(p.tool_names, p.start_insertion_mm, p.start_rotation_deg)
                       if name in self.robot.tools()) + \
            "; every carriage at its start mark (" + ", ".join(
                f"[{c.name}] {a.grbl_axis} {a.position_at_start:.1f} mm"
                for c, a in self.robot.axes() if a.dof == "insertion") + ")"
        if resume is not None and resume.completed:
            raise PlanRefused("the log shows this plan already finished; start a new run "
                              "without --resume.")
        fresh = resume is None or resume.last_done_move is None
        if fresh or rezeroed or not resume.position_known:
            if not fresh and not rezeroed:
                raise PlanRefused(
                    f"the log shows the position was lost ({resume.stop_reason or 'the run '
                    'ended while moving'}) after sub-step {resume.last_done_move}: put the robot "
                    f"back at V(0) ({v0}) and rerun with --resume LOG --rezeroed; the plan then "
                    "restarts from V(0).")
            if not confirm(f"Is the robot at V(0): {v0}? This becomes every board's work "
                           f"origin (G10 L20 P1).{_unlock_note(statuses)}"):
                raise PlanRefused("not confirmed that the robot is at V(0); nothing was moved.")
            for c, client in self._boards():
                self._unlock_if_alarm(client, statuses[c.name])
                self._send_setup(client, list(PREAMBLE) + [p.zero_line(c)])
            self.log.write("zero", durable=True)
            self.last_done_move = 0
            return 1
        first = resume.last_done_move + 1
        logged = resume.wpos or p.target(0)
        self._check_on_path(logged, resume.last_done_move)
        here = {c.name: self._wpos(client, statuses[c.name], c) for c, client in self._boards()}
        if all(self._matches(c.name, here[c.name], logged[c.name])
               for c in self.robot.controllers):
            move = p.moves[first - 1]
            if not confirm(f"Resume at {move.label} of {p.num_steps} from {_positions(here)} "
                           f"(as logged)?{_unlock_note(statuses)}"):
                raise PlanRefused("resume not confirmed; nothing was moved.")
            for c, client in self._boards():
                self._unlock_if_alarm(client, statuses[c.name])
                self._send_setup(client, list(PREAMBLE))
        else:
            question = (f"The boards report {_positions(here)} but the log's last position is "
                        f"{_positions(logged)} (a board resets when its port opens). Has the "
                        "robot NOT moved since the stop? The log's positions then become the "
                        f"work positions.{_unlock_note(statuses)}")
            if not confirm(question):
                raise PlanRefused("position not confirmed: re-zero at V(0) and rerun with "
                                  "--resume LOG --rezeroed.")
            for c, client in self._boards():
                self._unlock_if_alarm(client, statuses[c.name])
                words = " ".join(f"{a.grbl_axis}{v:.4f}" for a, v in zip(c.axes, logged[c.name]))
                self._send_setup(client, list(PREAMBLE) + [f"G10 L20 P1 {words}"])
            self.log.write("position_set", wpos=logged, durable=True)
        self.last_done_move = resume.last_done_move
        return first

    def _refuse_if_moving_at_connect(self, resume: ResumeState | None):
        """GRBL answers the connect-time soft reset with ALARM:3 when it stopped a board that
        was moving: something drove it, and its step count no longer matches the stage."""
        moving = [(c.name, client) for c, client in self._boards() if client.connect_alarms]
        if not moving:
            return
        name, client = moving[0]
        code = client.connect_alarms[0]
        again = "rerun with --resume LOG --rezeroed" if resume is not None else "rerun"
        message = (f"board '{name}' on {client.url} was moving when its port opened: the "
                   f"connect-time soft reset stopped it with ALARM:{code} "
                   f"({alarm_meaning(code)}), so its position is no longer trusted. It is "
                   "left locked (Alarm) and nothing of the plan was sent. Find what was "
                   f"driving it, put the robot back at V(0), then {again}.")
        self.log.write("stop", durable=True, board=name, reason=f"moving when the port opened: "
                       f"ALARM:{code}", position_known=False, wpos=None, message=message)
        raise PlanRefused(message)

    def _unlock_if_alarm(self, client: GrblClient, status: GrblStatus):
        if status.state == "Alarm":
            self.log.write("event", text="unlocking the controller ($X), as confirmed")
            client.unlock()

    @staticmethod
    def _send_setup(client: GrblClient, lines):
        for line in lines:
            client.send(line)
        client.refresh_work_offset()

    def _matches(self, board: str, a, b) -> bool:
        return all(abs(u - v) <= t for u, v, t in zip(a, b, self.tolerance[board]))

    def _check_on_path(self, wpos: dict, last_done: int):
        """A logged stop position must lie, board by board, on the straight segment to the
        next sub-step (a feed hold decelerates each board along its path, each axis within a
        microstep of the line), or resuming would be a move outside the plan. Boards are
        clocked apart, so a stop can catch one further along its segment than another (as
        their start within a sub-step differs by a line's round trip); each then resumes
        along its own segment."""
        a = self.program.target(last_done)
        b = self.program.target(min(last_done + 1, self.program.num_moves))
        for c in self.robot.controllers:
            lo, hi = 0.0, 1.0  # the path parameters s at which each axis is within tolerance
            for w, ai, bi, axis in zip(wpos[c.name], a[c.name], b[c.name], c.axes):
                t = REPORT_PRECISION + axis.resolution
                d = bi - ai
                if d == 0.0:
                    if abs(w - ai) > t:
                        lo, hi = 1.0, 0.0
                    continue
                s1, s2 = sorted(((w - ai - t) / d, (w - ai + t) / d))
                lo, hi = max(lo, s1), min(hi, s2)
            if lo > hi:
                raise PlanRefused(f"the logged position of board '{c.name}' "
                                  f"{_axes(c, wpos[c.name])} is not on the plan's path between "
                                  f"sub-steps {last_done} and {last_done + 1}; re-zero at V(0) "
                                  "and rerun with --resume LOG --rezeroed.")

    # -- motion -----------------------------------------------------------------------------
    def run(self, first_move: int, last_move: int | None = None):
        """Executes moves first_move..last_move; stops every board safely on any fault (the
        error raised then carries the StopReport as `stop`)."""
        last_move = self.program.num_moves if last_move is None else last_move
        try:
            with _first_sigint_only():
                self._run_moves(first_move, last_move)
        except KeyboardInterrupt:
            raise self.stop_on_interrupt() from None
        except GrblAlarm as e:
            board = getattr(e, "board", None)
            e.stop = self.stop_all(f"ALARM:{e.code} on board '{board}'", alarm=(board, e))
            e.args = (self._stopped(str(e), e.stop, board),)
            raise
        except GrblPortLost as e:
            board = getattr(e, "board", None)
            stop = self.stop_all(f"port lost on board '{board}': {e}", lost=board)
            lost = GrblPortLost(self._stopped(
                f"{str(e).rstrip('.')}; that board may have finished, stopped or lost power in "
                "this move: look at it and power it down if it still moves", stop, board))
            lost.stop = stop
            raise lost from None
        except ActuationError as e:  # error:N, a timeout, a position mismatch, a refusal
            board = getattr(e, "board", None)
            e.stop = self.stop_all(str(e))
            e.args = (self._stopped(str(e), e.stop, board),)
            raise

    def stop_on_interrupt(self) -> ExecutionInterrupted:
        """After a Ctrl-C: stops every board (a second Ctrl-C cannot cut it short) and
        returns the error to raise, its `stop` the StopReport."""
        with _sigint_deferred():
            stop = self.stop_all("interrupted by Ctrl-C")
        error = ExecutionInterrupted(self._stopped("Ctrl-C: feed hold, then soft reset", stop))
        error.stop = stop
        return error

    def _run_moves(self, first_move: int, last_move: int):
        for move in self.program.moves[first_move - 1:last_move]:
            self._move = move
            self.log.step = move.step
            self.log.write("step_start", move=move.index, substep=move.substep,
                           target={b.controller: list(b.position) for b in move.boards})
            self._execute(move)
            statuses = {}
            for c, client in self._boards():
                statuses[c.name] = _on_board(c.name, client.status)
                wpos = self._wpos(client, statuses[c.name], c)
                target = move.board(c.name).position
                if not self._matches(c.name, wpos, target):
                    error = ActuationError(
                        f"after {move.label} the board is at {_axes(c, wpos)} instead of "
                        f"{_axes(c, target)}: check $100-$102 and the wiring.")
                    error.board = c.name
                    raise error
            self.wpos = {c.name: list(self._wpos(client, statuses[c.name], c))
                         for c, client in self._boards()}
            self.log.write("step_done", move=move.index, substep=move.substep, durable=True,
                           wpos=self.wpos, mpos={name: list(s.mpos)
                                                 for name, s in statuses.items()})
            self.last_done_move = move.index
            self.on_move(move, statuses)
        self._move = None
        self.log.step = None
        if last_move == self.program.num_moves:
            for c, client in self._boards():
                for line in POSTAMBLE:
                    _on_board(c.name, client.send, line)
            self.final_wpos = {c.name: list(client.work_position()[:len(c.axes)])
                               for c, client in self._boards()}
            self.log.write("complete", wpos=self.final_wpos, durable=True)

    def _execute(self, move: Move):
        """Each moving board's lines but its last (a sub-step: the motion line; a re-grip:
        the switches, dwells and the stage's move), then every board's last line (G4)
        awaited together."""
        moving = [(b, self.clients[b.controller]) for b in move.boards if b.lines]
        for b, _ in moving:
            for line in b.lines:
                if line not in self._allowed[b.controller]:
                    raise PlanRefused(f"refusing to send '{line}' to board '{b.controller}': "
                                      "it is not in the plan.")
        timeout = 2.0 * move.duration_s + self.ack_margin_s
        pending = {}
        for b, client in moving:
            if self.character_counting:  # all at once, within GRBL's 128-byte buffer
                for line in b.lines[:-1]:
                    _on_board(b.controller, client.write_line, line)
                pending[b.controller] = list(b.lines)
            else:
                for line in b.lines[:-1]:
                    _on_board(b.controller, client.send, line, timeout_s=timeout)
                pending[b.controller] = [b.lines[-1]]
        for b, client in moving:
            _on_board(b.controller, client.write_line, b.lines[-1])
        deadline = time.monotonic() + timeout
        next_poll = time.monotonic() + self.poll_status_s
        while pending:
            for name in list(pending):
                client = self.clients[name]
                while pending[name] and _on_board(name, client.poll_response, pending[name][0]):
                    pending[name].pop(0)
                if not pending[name]:
                    del pending[name]
            now = time.monotonic()
            if pending and now > deadline:
                error = GrblTimeout(f"no answer to '{pending[sorted(pending)[0]][0]}' "
                                    f"within {timeout:.1f} s (2 x the "
                                    f"estimated {move.duration_s:.1f} s + --ack-margin "
                                    f"{self.ack_margin_s:g} s)")
                error.board = sorted(pending)[0]
                raise error
            if pending and now >= next_poll:
                for name in pending:
                    client = self.clients[name]
                    _on_board(name, client.realtime, b"?")
                    if client.last_status is not None:
                        self.on_status(name, client.last_status)
                next_poll = now + self.poll_status_s
            time.sleep(0.005)

    # -- stopping ---------------------------------------------------------------------------
    def stop_all(self, reason: str, *, alarm: tuple | None = None, lost: str | None = None
                 ) -> StopReport:
        """Feed hold on every board, wait until each has stopped, then a soft reset on every
        board; logs where each stopped. A board in alarm has stopped itself (its reset clears
        the lock-up); a board whose port is lost cannot be reached."""
        alarm_board, alarm_error = alarm if alarm else (None, None)
        unknown = {lost} if lost else set()
        held = {}
        for c, client in self._boards():
            if c.name in unknown or c.name == alarm_board:
                continue
            try:
                status = client.status()
                held[c.name] = status.is_stopped
                if not status.is_stopped:
                    client.feed_hold()
            except (GrblPortLost, GrblTimeout):
                unknown.add(c.name)
        deadline = time.monotonic() + self._deceleration_bound_s()
        for name in [n for n, done in held.items() if not done and n not in unknown]:
            while time.monotonic() < deadline:
                try:
                    if self.clients[name].status().is_stopped:
                        held[name] = True
                        break
                except (GrblPortLost, GrblTimeout):
                    unknown.add(name)
                    break
                time.sleep(0.02)
        wpos, states, known = {}, {}, {}
        for c, client in self._boards():
            if c.name in unknown:
                wpos[c.name], states[c.name], known[c.name] = None, "unknown", False
                continue
            try:
                # A board in alarm takes a reset only once GRBL has reported the alarm.
                alarms = (client.recover_from_alarm() if c.name == alarm_board else
                          client.soft_reset())
                status = client.status()
            except (GrblPortLost, GrblTimeout):
                wpos[c.name], states[c.name], known[c.name] = None, "unknown", False
                continue
            wpos[c.name] = self._wpos(client, status, c)
            states[c.name] = status.state
            if c.name == alarm_board:
                known[c.name] = alarm_error.position_retained
            else:
                known[c.name] = held.get(c.name, False) and 3 not in alarms
        position_known = all(known.values())
        self.log.write("stop", durable=True, reason=reason, position_known=position_known,
                       wpos={n: list(w) if w is not None else None for n, w in wpos.items()},
                       boards={n: {"state": states[n], "position_known": known[n]}
                               for n in wpos})
        return StopReport(reason, position_known, wpos, states)

    def _deceleration_bound_s(self) -> float:
        return 2.0 + max(a.max_feed_per_min / 60 / a.acceleration_per_s2
                         for _, a in self.robot.axes())

    def _stopped(self, what: str, stop: StopReport, board: str | None = None) -> str:
        """One line: in which plan step, on which board, what happened, that every board is
        stopped, and where."""
        where = [self._move.label] if self._move is not None else []
        where += [f"board '{board}'"] if board else []
        p, done = self.program, self.last_done_move
        text = (", ".join(where) + ": " if where else "") + \
            f"{what.rstrip('.')}. Every board is stopped. "
        if done:
            m = p.moves[done - 1]
            text += f"Last finished: {m.label} of {p.num_steps}"
        else:
            text += "Nothing finished since V(0)"
        positions = [f"[{c.name}] " + (_axes(c, stop.wpos[c.name]) + f" {stop.states[c.name]}"
                                       if stop.wpos[c.name] is not None else "unknown")
                     for c in self.robot.controllers]
        text += "; positions from V(0): " + ", ".join(positions)
        if not stop.position_known:
            text += "; the position is NOT trustworthy (lost steps are likely): put the robot " \
                    "back at V(0) and resume with --rezeroed"
        return text + "."


def _unlock_note(statuses: dict[str, GrblStatus]) -> str:
    locked = [name for name, status in statuses.items() if status.state == "Alarm"]
    if not locked:
        return ""
    if len(locked) == 1:
        return f" Board '{locked[0]}' is locked (Alarm); confirming unlocks it ($X)."
    return (f" Boards {', '.join(repr(n) for n in locked)} are locked (Alarm); confirming "
            "unlocks them ($X).")


def _on_board(name: str, call, *args, **kwargs):
    """`call` on board `name`; an error raised says which board."""
    try:
        return call(*args, **kwargs)
    except ActuationError as e:
        e.board = name
        raise


def _axes(controller, values) -> str:
    return " ".join(f"{a.grbl_axis}={v:.4f}" for a, v in zip(controller.axes, values))


def _positions(wpos: dict) -> str:
    return ", ".join(f"[{name}] " + " ".join(f"{v:.4f}" for v in values)
                     for name, values in wpos.items())


@contextlib.contextmanager
def _first_sigint_only():
    """The first Ctrl-C raises KeyboardInterrupt; later ones are deferred (see below), so a
    second press cannot cut the safe stop short."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def first(signum, frame):
        signal.signal(signal.SIGINT, _polite)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, first)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _polite(signum, frame):
    print("stopping the robot safely (feed hold, then reset); please wait", flush=True)


@contextlib.contextmanager
def _sigint_deferred():
    """A second Ctrl-C must not abort the feed hold + reset that makes the robot safe."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _polite)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
