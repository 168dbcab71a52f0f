"""Runs a checked G-code Program on a connected GRBL client: settings check, zeroing or
resuming, one plan step at a time, and a safe stop on every fault.

Safe stop: `!` feed hold, wait for Hold:0 (decelerated and stopped), then 0x18 soft reset to
flush anything buffered. GRBL 1.1 keeps its step count across a reset made in Hold:0, so the
position stays known; a reset while still moving raises ALARM:3 and the position is lost.
Only lines of the Program are ever sent (plus `$`/`G10 L20` bookkeeping, never motion).
"""

import contextlib
import dataclasses
import signal
import threading
import time
from typing import Callable

from drake_cath.actuation.gcode import POSTAMBLE, PREAMBLE, SYNC, Program
from drake_cath.actuation.grbl_client import GrblClient, GrblStatus
from drake_cath.actuation.grbl_codes import (ExecutionInterrupted, GrblAlarm, GrblPortLost,
                                             GrblTimeout, PlanRefused, alarm_meaning)
from drake_cath.actuation.mechanism import format_setting, settings_mismatches
from drake_cath.actuation.run_log import ResumeState, RunLog
from drake_cath.core.errors import ActuationError

REPORT_PRECISION = 1e-3  # GRBL reports positions with 3 decimals
Confirm = Callable[[str], bool]


@dataclasses.dataclass
class StopReport:
    reason: str
    position_known: bool
    wpos: tuple[float, float] | None
    state: str


class PlanRun:
    """One execution session of `program` over `client`, logged to `log`."""

    def __init__(self, program: Program, client: GrblClient, log: RunLog, *,
                 character_counting: bool = False, poll_status_s: float = 0.2,
                 on_step: Callable | None = None, on_status: Callable | None = None):
        self.program, self.client, self.log = program, client, log
        self.character_counting = character_counting
        self.poll_status_s = poll_status_s
        self.on_step = on_step or (lambda move, status: None)
        self.on_status = on_status
        ins, rot = program.mechanism.insertion, program.mechanism.rotation
        self.tolerance = (0.5 * REPORT_PRECISION + 0.5 * ins.resolution_mm,
                          0.5 * REPORT_PRECISION + 0.5 * rot.resolution_deg)
        self.last_done_step = 0
        self._allowed = program.allowed_motion_lines() | set(PREAMBLE) | set(POSTAMBLE) | {SYNC}

    # -- before any motion ----------------------------------------------------------------
    def settings_mismatches(self):
        return settings_mismatches(self.program.mechanism.grbl_settings(),
                                   self.client.read_settings())

    def require_settings(self):
        mismatches = self.settings_mismatches()
        if mismatches:
            listed = ", ".join(f"${n}={'absent' if a is None else a} (want {format_setting(w)})"
                               for n, w, a in mismatches)
            raise PlanRefused(f"the controller's settings differ from "
                              f"{self.program.mechanism.settings_path()}: {listed}; nothing was "
                              "moved. Write them with --apply-settings.")

    def prepare(self, resume: ResumeState | None, rezeroed: bool, confirm: Confirm) -> int:
        """Sets or checks the work origin; returns the first plan step to execute."""
        p, mech = self.program, self.program.mechanism
        self._refuse_if_moving_at_connect(resume)
        status = self.client.status()
        if status.state not in ("Idle", "Alarm"):
            raise PlanRefused(f"the controller is in state {status.state}, not Idle: something "
                              "else may be driving it. Stop it (reset or power-cycle) first; "
                              "nothing was sent.")
        v0 = (f"tool {p.tool_index + 1} '{p.tool_name}' inserted {p.start_insertion_mm:.3f} mm "
              f"and turned {p.start_rotation_deg:.2f} deg from its bend reference, carriage at "
              f"{mech.insertion.stage_position_at_start_mm:.1f} mm")
        if resume is not None and resume.completed:
            raise PlanRefused("the log shows this plan already finished; start a new run "
                              "without --resume.")
        fresh = resume is None or resume.last_done_step is None
        if fresh or rezeroed or not resume.position_known:
            if not fresh and not rezeroed:
                raise PlanRefused(
                    f"the log shows the position was lost ({resume.stop_reason or 'the run '
                    'ended while moving'}) after step {resume.last_done_step}: put the robot back "
                    f"at V(0) ({v0}) and rerun with --resume LOG --rezeroed; the plan then "
                    "restarts from V(0).")
            if not confirm(f"Is the robot at V(0): {v0}? This becomes the work origin "
                           f"(G10 L20 P1 X0 Y0).{_unlock_note(status)}"):
                raise PlanRefused("not confirmed that the robot is at V(0); nothing was moved.")
            self._unlock_if_alarm(status)
            self._send_setup(list(PREAMBLE) + ["G10 L20 P1 X0 Y0"])
            self.log.write("zero", durable=True)
            self.last_done_step = 0
            return 1
        first = resume.last_done_step + 1
        self._check_on_path(resume.wpos, resume.last_done_step)
        here = self.client.work_position(status)[:2]
        if self._matches(here, resume.wpos):
            question = (f"Resume at plan step {first} of {p.num_steps} from X={here[0]:.4f} mm, "
                        f"Y={here[1]:.2f} deg (as logged)?{_unlock_note(status)}")
            if not confirm(question):
                raise PlanRefused("resume not confirmed; nothing was moved.")
            self._unlock_if_alarm(status)
            self._send_setup(list(PREAMBLE))
        else:
            question = (f"The controller reports X={here[0]:.4f} mm, Y={here[1]:.2f} deg but the "
                        f"log's last position is X={resume.wpos[0]:.4f} mm, Y={resume.wpos[1]:.2f}"
                        " deg (a board resets when its port opens). Has the stage NOT moved "
                        "since the stop? The log's position then becomes the work position."
                        f"{_unlock_note(status)}")
            if not confirm(question):
                raise PlanRefused("position not confirmed: re-zero at V(0) and rerun with "
                                  "--resume LOG --rezeroed.")
            self._unlock_if_alarm(status)
            x, y = resume.wpos
            self._send_setup(list(PREAMBLE) + [f"G10 L20 P1 X{x:.4f} Y{y:.4f}"])
            self.log.write("position_set", wpos=[x, y], durable=True)
        self.last_done_step = resume.last_done_step
        return first

    def _refuse_if_moving_at_connect(self, resume: ResumeState | None):
        """GRBL answers the connect-time soft reset with ALARM:3 when it stopped a board that
        was moving: something drove it, and its step count no longer matches the stage."""
        alarms = self.client.connect_alarms
        if not alarms:
            return
        again = "rerun with --resume LOG --rezeroed" if resume is not None else "rerun"
        message = (f"the controller on {self.client.url} was moving when its port opened: the "
                   f"connect-time soft reset stopped it with ALARM:{alarms[0]} "
                   f"({alarm_meaning(alarms[0])}), so its position is no longer trusted. It is "
                   "left locked (Alarm) and nothing of the plan was sent. Find what was "
                   f"driving it, put the robot back at V(0), then {again}.")
        self.log.write("stop", durable=True, reason=f"moving when the port opened: ALARM:"
                       f"{alarms[0]}", position_known=False, wpos=None, message=message)
        raise PlanRefused(message)

    def _unlock_if_alarm(self, status: GrblStatus):
        if status.state == "Alarm":
            self.log.write("event", text="unlocking the controller ($X), as confirmed")
            self.client.unlock()

    def _send_setup(self, lines):
        for line in lines:
            self.client.send(line)
        self.client.refresh_work_offset()

    def _matches(self, a, b) -> bool:
        return all(abs(u - v) <= t for u, v, t in zip(a, b, self.tolerance))

    def _check_on_path(self, wpos, last_done: int):
        """A logged stop position must lie on the segment to the next step (a feed hold
        decelerates along the path, each axis within a microstep of the straight line), or
        resuming would be a move outside the plan."""
        ins, rot = self.program.mechanism.insertion, self.program.mechanism.rotation
        tolerance = (REPORT_PRECISION + ins.resolution_mm, REPORT_PRECISION + rot.resolution_deg)
        a = self.program.target(last_done)
        b = self.program.target(min(last_done + 1, self.program.num_steps))
        lo, hi = 0.0, 1.0  # the path parameters s at which each axis is within tolerance
        for w, ai, bi, t in zip(wpos, a, b, tolerance):
            d = bi - ai
            if d == 0.0:
                if abs(w - ai) > t:
                    lo, hi = 1.0, 0.0
                continue
            s1, s2 = sorted(((w - ai - t) / d, (w - ai + t) / d))
            lo, hi = max(lo, s1), min(hi, s2)
        if lo > hi:
            raise PlanRefused(f"the logged position X={wpos[0]:.4f}, Y={wpos[1]:.2f} is not on "
                              f"the plan's path between steps {last_done} and {last_done + 1}; "
                              "re-zero at V(0) and rerun with --resume LOG --rezeroed.")

    # -- motion -----------------------------------------------------------------------------
    def run(self, first_step: int, last_step: int | None = None) -> GrblStatus:
        """Executes plan steps first_step..last_step; stops the robot safely on any fault."""
        last_step = self.program.num_steps if last_step is None else last_step
        try:
            with _first_sigint_only():
                return self._run_steps(first_step, last_step)
        except KeyboardInterrupt:
            with _sigint_deferred():
                stop = self.safe_stop("interrupted by Ctrl-C")
            raise ExecutionInterrupted(self._stopped_message(stop, "Ctrl-C: feed hold, then "
                                                                   "soft reset")) from None
        except GrblAlarm as e:
            e.step = self.log.step
            stop = self._after_alarm(e)
            e.args = (f"{e} {self._where(stop)}",)
            raise
        except GrblPortLost as e:
            self.log.write("stop", durable=True, reason=f"port lost: {e}", position_known=False,
                           wpos=None, message=str(e))
            raise GrblPortLost(
                f"{str(e).rstrip('.')} during plan step {self.log.step}: the controller may have "
                "finished, stopped or lost power in that move; look at the robot and power it "
                f"down if it still moves. Last acknowledged step {self.last_done_step}; the "
                "position is unknown: put the robot back at V(0) and rerun with --resume LOG "
                "--rezeroed on the reconnected port.") from None
        except ActuationError as e:  # error:N, a timeout, a position mismatch, a refusal
            stop = self.safe_stop(str(e))
            e.args = (f"{e} The robot is stopped. {self._where(stop)}",)
            raise

    def _run_steps(self, first_step: int, last_step: int) -> GrblStatus:
        status = self.client.status()
        for move in self.program.moves[first_step - 1:last_step]:
            self.log.step = move.step
            self.log.write("step_start", target=[move.x_mm, move.y_deg])
            self._send_step(move)
            status = self.client.status()
            wpos = self.client.work_position(status)[:2]
            if not self._matches(wpos, (move.x_mm, move.y_deg)):
                raise ActuationError(
                    f"after step {move.step} the controller is at X={wpos[0]:.4f} mm, "
                    f"Y={wpos[1]:.3f} deg instead of X={move.x_mm:.4f}, Y={move.y_deg:.3f}: "
                    "check $100/$101 and the wiring.")
            self.log.write("step_done", wpos=list(wpos), mpos=list(status.mpos[:2]),
                           durable=True)
            self.last_done_step = move.step
            self.on_step(move, status)
        self.log.step = None
        if last_step == self.program.num_steps:
            for line in POSTAMBLE:
                self.client.send(line)
            self.log.write("complete", wpos=list(self.client.work_position(status)[:2]),
                           durable=True)
        return status

    def _send_step(self, move):
        for line in move.lines:
            if line not in self._allowed:
                raise PlanRefused(f"refusing to send '{line}': it is not in the plan.")
        timeout = 2.0 * move.duration_s + 5.0
        if self.character_counting:
            self.client.stream(list(move.lines), character_counting=True, timeout_s=timeout,
                               poll_status_s=self.poll_status_s, on_status=self.on_status)
            return
        for line in move.lines:
            poll = self.poll_status_s if line == SYNC else 0.0
            self.client.send(line, timeout_s=timeout, poll_status_s=poll,
                             on_status=self.on_status)

    # -- stopping ---------------------------------------------------------------------------
    def safe_stop(self, reason: str) -> StopReport:
        """Feed hold until Hold:0, then soft reset; logs where the robot stopped."""
        try:
            status = self.client.status()
            hold_complete = status.is_stopped
            if not hold_complete:
                self.client.feed_hold()
                deadline = time.monotonic() + self._deceleration_bound_s()
                while time.monotonic() < deadline:
                    status = self.client.status()
                    if status.is_stopped:
                        hold_complete = True
                        break
                    time.sleep(0.02)
            alarms = self.client.soft_reset()
            status = self.client.status()
        except (GrblPortLost, GrblTimeout) as e:
            self.log.write("stop", durable=True, reason=f"{reason}; then {e}",
                           position_known=False, wpos=None, message=str(e))
            return StopReport(reason, False, None, "unknown")
        known = hold_complete and 3 not in alarms
        wpos = self.client.work_position(status)[:2]
        self.log.write("stop", durable=True, reason=reason, position_known=known,
                       wpos=list(wpos), state=status.state, alarms=alarms)
        return StopReport(reason, known, wpos, status.state)

    def _after_alarm(self, alarm: GrblAlarm) -> StopReport:
        """GRBL already stopped itself; a reset, once GRBL takes one, clears a critical
        alarm's lock-up and makes it answer `?` again."""
        try:
            self.client.recover_from_alarm()
            status = self.client.status()
            wpos = self.client.work_position(status)[:2]
        except (GrblPortLost, GrblTimeout):
            status, wpos = None, None
        known = alarm.position_retained and wpos is not None
        self.log.write("stop", durable=True, reason=f"ALARM:{alarm.code}", position_known=known,
                       wpos=list(wpos) if wpos else None, message=str(alarm))
        return StopReport(f"ALARM:{alarm.code}", known, wpos, status.state if status else "?")

    def _deceleration_bound_s(self) -> float:
        ins, rot = self.program.mechanism.insertion, self.program.mechanism.rotation
        return 2.0 + max(ins.max_feed_mm_min / 60 / ins.acceleration_mm_s2,
                         rot.max_feed_deg_min / 60 / rot.acceleration_deg_s2)

    def _where(self, stop: StopReport) -> str:
        p = self.program
        done = self.last_done_step
        text = f"Last acknowledged step {done} of {p.num_steps}"
        if done:
            m = p.moves[done - 1]
            text += (f" (M={m.segments}, insertion {m.plan_insertion_mm:.3f} mm, rotation "
                     f"{m.plan_rotation_deg:.2f} deg)")
        if stop.wpos is None:
            return text + "; the robot's position is unknown."
        x, y = stop.wpos
        where = (f"; the robot is at X={x:.4f} mm, Y={y:.2f} deg from V(0) (tool insertion "
                 f"{p.start_insertion_mm + x:.3f} mm, rotation {p.start_rotation_deg + y:.2f} deg,"
                 f" carriage at {p.mechanism.insertion.stage_position_at_start_mm + x:.3f} mm), "
                 f"controller {stop.state}")
        if not stop.position_known:
            where += ", but that position is NOT trustworthy (lost steps are likely)"
        return text + where + "."

    def _stopped_message(self, stop: StopReport, what: str) -> str:
        return f"{what} during plan step {self.log.step}. The robot is stopped. {self._where(stop)}"


def _unlock_note(status: GrblStatus) -> str:
    if status.state != "Alarm":
        return ""
    return " The controller is locked (Alarm); confirming unlocks it ($X)."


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
