"""SimulatedGrblController: a simulator of a GRBL 1.1h board on a real pseudo-terminal.

This is a simulator, not firmware: it stands in for the Arduino Uno + CNC Shield when no
robot is attached (tests, `drake-cath execute --simulator`). It owns a real pty from
`os.openpty()` and runs in a thread, so clients talk to it through the same pyserial code
path as to `/dev/ttyACM0`. What it answers, and where in GRBL 1.1h's source each answer comes
from, is the table in tests/test_actuation_grbl_fidelity.py. In short:

- the line protocol (protocol.c `protocol_main_loop`, report.c `report_status_message`): one
  `ok`/`error:N` per line, `\\r` or `\\n` ends a line; the 128-byte receive buffer drops what
  overflows it; a motion line waits for a free planner block (15 on an Uno) before its `ok`;
  G4, G10 wait for the planner to empty; nothing is read during a feed hold;
- `$` commands as system.c `system_execute_line` answers them (`$$`, `$#`, `$G`, `$I`, `$N`,
  `$X`, `$H`, `$J=` jogs, `$N=v`), with its error:8 outside Idle/Alarm; `$` settings and G54
  live in EEPROM: they survive a soft reset and `power_cycle()`;
- status reports as report.c `report_realtime_status` builds them: MPos or WPos by `$10`, `Bf`,
  `FS` the instantaneous feed, `WCO` and `Ov` on their refresh counters;
- realtime bytes: `?`, `!` (Hold:1 while decelerating, Hold:0 stopped; a jog is cancelled),
  `~`, 0x85 jog cancel, 0x18 reset. A reset while moving stops the steppers at once, answers
  `ALARM:3` after stepper.c `st_go_idle`'s $1 ms dwell, waits report.c `report_alarm_message`'s
  500 ms, answers `ok` to the line it interrupted, then the banner. ALARM:1/2 (a hard or soft
  limit, from `SimulatorFaults`) wait the same 500 ms, print `[MSG:Reset to continue]`, drop
  every reset that came before it and answer nothing, not even `?`, until the next 0x18
  (protocol.c `protocol_exec_rt_system`). The alarm state survives the reset (main.c).

The firmware's own delays ($1 ms and 500 ms) are wall-clock time (`firmware_delays=False`
drops them); motion takes simulated time, `time_scale` wall seconds per simulated second (0.1
runs ten times faster), along the planner model of simulator_motion.py. G-code is a subset:
G0 G1 G4 G10 L2/L20 G20 G21 G54 G90 G91 G93 G94, the accessory outputs M3 M4 M5 (spindle,
on with S > 0) and M8 M9 (flood coolant; M7 answers error:20 as with the stock config.h), shown
as `|A:` beside `|Ov:`, and F X Y Z P L N S words; other G/M codes answer error:20 (real GRBL
runs many of them); simulator_lines.py interprets the lines.
Fault hooks (`SimulatorFaults`) reproduce what tests need: no banner, error:N on a motion
line, an alarm mid-move, and the port vanishing mid-move.
"""

import collections
import dataclasses
import os
import select
import threading
import time
import tty
from typing import Callable

from drake_cath.actuation.simulator_lines import GrblLineInterpreter
from drake_cath.actuation.simulator_motion import PLANNER_BLOCKS, Block, Ramp

BANNER = "Grbl 1.1h ['$' for help]"
# GRBL 1.1h DEFAULTS_GENERIC, what a freshly flashed board reports.
STOCK_SETTINGS = {0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002,
                  13: 0, 20: 0, 21: 0, 22: 0, 23: 0, 24: 25.0, 25: 500.0, 26: 250, 27: 1.0,
                  30: 1000, 31: 0, 32: 0, 100: 250.0, 101: 250.0, 102: 250.0, 110: 500.0,
                  111: 500.0, 112: 500.0, 120: 10.0, 121: 10.0, 122: 10.0, 130: 200.0,
                  131: 200.0, 132: 200.0}
ALARM_MESSAGE_DELAY_S = 0.5  # report.c report_alarm_message: delay_ms(500)
RX_BUFFER_BYTES = 128
JOG_CANCEL = 0x85
# config.h REPORT_WCO_REFRESH_{BUSY,IDLE}_COUNT and REPORT_OVR_REFRESH_{BUSY,IDLE}_COUNT
WCO_REFRESH, OVR_REFRESH = (30, 10), (20, 10)
_BUSY_STATES = ("Run", "Hold", "Jog")


@dataclasses.dataclass
class SimulatorFaults:
    """One-shot faults; motion lines (G0/G1 with axis words) are counted from 1 since start."""
    silent: bool = False  # never answers: no banner, no ok (a dead board, wrong port or baud)
    error_on_motion_line: int | None = None
    error_code: int = 33
    alarm_on_motion_line: int | None = None  # ALARM halfway through that line's move
    alarm_code: int = 1
    close_on_motion_line: int | None = None  # the pty closes halfway through that move


class SimulatedGrblController(GrblLineInterpreter):
    """A simulator of GRBL 1.1h on a pty; see the module docstring. Use as a context manager."""

    def __init__(self, settings: dict[int, float] | None = None, *, time_scale: float = 1.0,
                 faults: SimulatorFaults | None = None, firmware_delays: bool = True):
        self.settings = dict(STOCK_SETTINGS)  # EEPROM
        self.settings.update(settings or {})
        self.time_scale = time_scale
        self.faults = faults or SimulatorFaults()
        self.firmware_delays = firmware_delays
        self.lines_received: list[str] = []
        self._lock = threading.RLock()
        self._steps = [0.0, 0.0, 0.0]  # machine position in steps (fractional while moving)
        self._g54 = [0.0, 0.0, 0.0]  # EEPROM
        self._state = "Idle"
        self._motion_lines = 0
        self._events: list[tuple[float, Callable[[], None]]] = []
        self._reset_machine()
        self._master = self._slave = None
        self._thread = None
        self._running = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> "SimulatedGrblController":
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self._port = os.ttyname(self._slave)
        self._running = True
        self._clock = time.monotonic()
        self._write_banner()
        self._thread = threading.Thread(target=self._loop, name="grbl-simulator", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> str:
        """The pty path clients open, e.g. /dev/pts/7."""
        return self._port

    def close(self):
        self._running = False
        if self._thread and self._thread is not threading.current_thread():
            self._thread.join(timeout=2)
        self._close_fds()

    def __enter__(self):
        return self if self._thread is not None else self.start()

    def __exit__(self, *exc):
        self.close()

    @property
    def is_open(self) -> bool:
        return self._master is not None

    def power_cycle(self):
        """The board loses power and boots: the step counters restart at 0 where the stage
        stands, G92 and the parser modes are gone; `$` settings and G54 (EEPROM) remain."""
        with self._lock:
            self._steps = [0.0, 0.0, 0.0]
            self._state = "Alarm" if self.settings[22] else "Idle"  # main.c HOMING_INIT_LOCK
            self._reset_machine()
            self._write_banner()

    # -- what tests and users inspect ------------------------------------------------------
    def machine_position(self) -> tuple[float, float, float]:
        with self._lock:
            return tuple(round(s) / self._spu(i) for i, s in enumerate(self._steps))

    def machine_steps(self) -> tuple[int, int, int]:
        """The step counters GRBL keeps (MPos = steps / $10x)."""
        with self._lock:
            return tuple(round(s) for s in self._steps)

    def work_position(self) -> tuple[float, float, float]:
        with self._lock:
            return tuple(m - o for m, o in zip(self.machine_position(), self._offset()))

    @property
    def state(self) -> str:
        with self._lock:
            return self._state

    @property
    def awaiting_reset(self) -> bool:
        """After ALARM:1/2: '[MSG:Reset to continue]', deaf to everything but 0x18."""
        with self._lock:
            return self._critical

    def is_moving(self) -> bool:
        with self._lock:
            return self._ramp is not None

    def hand_move_to(self, x: float, y: float):
        """The operator moves the stage by hand (drivers off): machine position changes."""
        with self._lock:
            self._steps[0], self._steps[1] = x * self._spu(0), y * self._spu(1)

    # -- the serial side -------------------------------------------------------------------
    def _loop(self):
        while self._running:
            fd = self._master
            if fd is None:
                break
            try:
                ready, _, _ = select.select([fd], [], [], 0.002)
                data = os.read(fd, 4096) if ready else b""
            except (OSError, ValueError):
                data = b""
            with self._lock:
                if self._master is None:
                    break
                for byte in data:
                    self._on_byte(byte)
                self._advance()
                self._run_due_events()
                if self._main_loop_free():
                    if self._status_pending:
                        self._status_pending = False
                        self._status_report()
                    self._run_pending_lines()

    def _write(self, text: str):
        if self._master is None or self.faults.silent:
            return
        try:
            os.write(self._master, text.encode("ascii"))
        except (BlockingIOError, OSError):
            pass  # nobody is reading: like a UART with no listener

    def _write_line(self, text: str):
        self._write(text + "\r\n")

    def _write_banner(self):
        self._write("\r\n" + BANNER + "\r\n")  # report.c report_init_message
        if self._state == "Alarm":  # protocol.c protocol_main_loop
            self._write_line("[MSG:'$H'|'$X' to unlock]")

    def _close_fds(self):
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def _on_byte(self, byte: int):
        if self.faults.silent:
            return
        if byte == ord("?"):
            self._status_pending = True  # a flag: several '?' before it is served make one
        elif byte == ord("!"):
            self._feed_hold()
        elif byte == ord("~"):
            self._cycle_start()
        elif byte == 0x18:
            self._reset_byte()
        elif byte == JOG_CANCEL:
            if self._state == "Jog":
                self._feed_hold()
        elif byte >= 0x80:
            pass  # overrides and other extended realtime commands are not simulated
        elif self._rx_pending_bytes() >= RX_BUFFER_BYTES - 1:
            pass  # serial.c: a full receive ring drops the byte
        elif byte in (ord("\n"), ord("\r")):
            self._lines.append(self._rx)
            self._rx = ""
        else:
            self._rx += chr(byte)

    def _rx_pending_bytes(self) -> int:
        lines = list(self._lines)[1:] if self._head_started else list(self._lines)
        return len(self._rx) + sum(len(line) + 1 for line in lines)

    def _main_loop_free(self) -> bool:
        return (not self._critical and not self._reset_latched
                and time.monotonic() >= self._busy_until)

    def _schedule(self, delay_s: float, action: Callable[[], None]):
        self._events.append((time.monotonic() + delay_s, action))

    def _run_due_events(self):
        now = time.monotonic()
        due = [e for e in self._events if e[0] <= now]
        self._events = [e for e in self._events if e[0] > now]
        for _, action in sorted(due, key=lambda e: e[0]):
            action()

    # -- realtime commands -----------------------------------------------------------------
    def _feed_hold(self):
        if self._state in ("Alarm", "Check", "Sleep") or self._reset_latched:
            return
        if self._state == "Idle":
            self._state, self._hold_done = "Hold", True  # suspended with nothing to stop
        elif self._state in ("Run", "Jog"):
            if self._state == "Jog":
                self._jog_cancel = True
            else:
                self._state, self._hold_done = "Hold", False
            self._decelerate()

    def _cycle_start(self):
        if self._state == "Hold" and self._hold_done:
            self._hold_done = False
            self._state = "Run" if self._planner else "Idle"
            if self._planner:
                self._start_ramp(0.0)

    def _reset_byte(self):
        if self._reset_latched:
            return  # motion_control.c mc_reset: a reset is already under way
        self._reset_latched = True
        if self._critical:
            self._finish_reset()
        elif self._motion_active():
            self._kill_motion()
            self._raise_alarm(3)
        else:
            self._finish_reset()

    def _motion_active(self) -> bool:
        """mc_reset's test: a cycle or jog, or a hold still decelerating."""
        return self._state in ("Run", "Jog") or (self._state == "Hold" and not self._hold_done)

    def _kill_motion(self):
        self._steps = [float(round(s)) for s in self._steps]
        self._planner.clear()
        self._ramp, self._speed = None, 0.0
        self._state = "Alarm"

    def _raise_alarm(self, code: int):
        """st_go_idle dwells $1 ms (the alarm is set), then the main loop reports the alarm."""
        dwell = float(self.settings[1]) / 1000.0 if self.firmware_delays else 0.0
        self._busy_until = time.monotonic() + dwell
        self._schedule(dwell, lambda: self._report_alarm(code))

    def _report_alarm(self, code: int):
        self._write_line(f"ALARM:{code}")
        delay = ALARM_MESSAGE_DELAY_S if self.firmware_delays else 0.0
        self._busy_until = time.monotonic() + delay
        self._schedule(delay, self._enter_critical if code in (1, 2) else self._finish_reset)

    def _enter_critical(self):
        self._write_line("[MSG:Reset to continue]")
        self._reset_latched, self._critical = False, True  # resets before now are dropped

    def _finish_reset(self):
        if self._lines and self._head_started:
            self._write_line("ok")  # the line GRBL was executing returns when it aborts
        if self._state != "Alarm":
            self._state = "Idle"
        self._reset_machine()
        self._write_banner()

    def _reset_machine(self):
        """main.c's re-initialisation: everything but the step counters, EEPROM and the alarm."""
        self._steps = [float(round(s)) for s in self._steps]
        self._reset_parser()
        self._rx, self._lines = "", collections.deque()
        self._head_started, self._continuation = False, None
        self._planner: collections.deque[Block] = collections.deque()
        self._ramp, self._ramp_t, self._ramp_from, self._speed = None, 0.0, 0.0, 0.0
        self._hold_done, self._jog_cancel = True, False
        self._reset_latched, self._critical, self._busy_until = False, False, 0.0
        self._status_pending = False
        self._wco_counter = self._ovr_counter = 0
        self._events = []
        self._closing_fault = False

    # -- motion ----------------------------------------------------------------------------
    def _spu(self, axis: int) -> float:
        return float(self.settings[100 + axis])

    def _offset(self) -> list[float]:
        return [g + o for g, o in zip(self._g54, self._g92)]

    def _queue_block(self, block: Block):
        self._planner.append(block)
        if self._state == "Idle":
            self._state = "Jog" if block.jog else "Run"
            self._start_ramp(0.0)

    def _start_ramp(self, v0: float, *, stop_within: float | None = None):
        block = self._planner[0]
        if stop_within is None:
            self._ramp = Ramp(v0, block.rate, block.accel, block.remaining)
        else:
            self._ramp = Ramp(v0, v0, block.accel, stop_within)
        self._ramp_t, self._ramp_from = 0.0, block.done

    def _decelerate(self):
        if self._ramp is None or not self._planner:
            self._hold_done = True
            return
        block = self._planner[0]
        v = self._speed
        self._start_ramp(v, stop_within=min(v * v / (2.0 * block.accel), block.remaining))

    def _advance(self):
        now = time.monotonic()
        dt = (now - self._clock) / self.time_scale
        self._clock = now
        while dt > 0 and self._ramp is not None and self._planner:
            block, ramp = self._planner[0], self._ramp
            used = min(dt, max(ramp.duration - self._ramp_t, 0.0))
            dt -= used
            self._ramp_t += used
            covered, self._speed = ramp.at(self._ramp_t)
            block.done = self._ramp_from + covered
            if block.fault and block.done >= 0.5 * block.length:
                self._fire_fault(block)
                return
            self._steps = block.steps_at(block.done)
            if self._ramp_t < ramp.duration:
                continue
            stopping = (self._state == "Hold" and not self._hold_done) or self._jog_cancel
            if block.remaining <= 1e-9 * max(block.length, 1.0):
                self._steps = [float(t) for t in block.target]
                self._planner.popleft()
            self._ramp, self._speed = None, 0.0
            if stopping:
                self._end_hold()
                return
            if self._planner:
                self._start_ramp(0.0)
            else:
                self._state = "Idle"  # protocol.c EXEC_CYCLE_STOP: cycle or jog complete

    def _end_hold(self):
        if self._jog_cancel:  # protocol.c: a cancelled jog flushes the planner and idles
            self._planner.clear()
            self._jog_cancel, self._state = False, "Idle"
            self._steps = [float(round(s)) for s in self._steps]
        else:
            self._hold_done = True

    def _fire_fault(self, block: Block):
        block.fault = ""
        if self._closing_fault:
            self._closing_fault = False
            self._running = False
            self._planner.clear()
            self._ramp = None
            self._close_fds()
            return
        # limits.c: a hard limit calls mc_reset (the reset is under way) and sets the alarm.
        self._reset_latched = True
        self._kill_motion()
        self._raise_alarm(self.faults.alarm_code)

    # -- reports ---------------------------------------------------------------------------
    def _status_report(self):
        """report.c report_realtime_status."""
        state = self._state
        if state == "Hold":
            state = f"Hold:{0 if self._hold_done else 1}"
        busy = self._state in _BUSY_STATES
        mask = int(self.settings[10])
        wco = self._offset()
        position = [round(s) / self._spu(i) for i, s in enumerate(self._steps)]
        if not mask & 1:
            position = [p - o for p, o in zip(position, wco)]
        fields = [state, ("MPos:" if mask & 1 else "WPos:") + _axes(position)]
        if mask & 2:
            fields.append(f"Bf:{PLANNER_BLOCKS - len(self._planner)},"
                          f"{RX_BUFFER_BYTES - self._rx_pending_bytes()}")
        fields.append(f"FS:{self._speed * 60.0:.0f},0")
        if self._wco_counter > 0:
            self._wco_counter -= 1
        else:
            self._wco_counter = WCO_REFRESH[0 if busy else 1] - 1
            if self._ovr_counter == 0:
                self._ovr_counter = 1  # the overrides follow in the next report
            fields.append("WCO:" + _axes(wco))
        if self._ovr_counter > 0:
            self._ovr_counter -= 1
        else:
            self._ovr_counter = OVR_REFRESH[0 if busy else 1] - 1
            fields.append("Ov:100,100,100")
            if self.accessory_letters():  # report.c: `|A:` follows `|Ov:` when any is on
                fields.append("A:" + self.accessory_letters())
        self._write_line("<" + "|".join(fields) + ">")


def _axes(values) -> str:
    return ",".join(f"{v + 0.0:.3f}" for v in values)  # + 0.0: -0.0 prints 0.000, as in GRBL
