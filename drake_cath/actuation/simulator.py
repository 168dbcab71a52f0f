"""SimulatedGrblController: a simulator of a GRBL 1.1h board on a real pseudo-terminal.

This is a simulator, not firmware: it stands in for the Arduino Uno + CNC Shield when no
robot is attached (tests, `drake-cath execute --simulator`). It owns a real pty from
`os.openpty()` and runs in a thread, so clients talk to it through the same pyserial code
path as to `/dev/ttyACM0`. It speaks GRBL 1.1's line protocol: the banner, exactly one
`ok`/`error:N` per line, `$$`, `$N=v`, `$#`, `$X`, `?` status reports with MPos, `!` feed
hold (Hold:1 while decelerating, Hold:0 when stopped), `~` resume, and 0x18 soft reset
(ALARM:3 when reset while moving or decelerating, GRBL 1.1's rule). G-code subset: G0 G1
G4 G10 L2/L20 G20 G21 G54 G90 G91 G93 G94 and F X Y Z P L N words; other commands answer
error:20 (simulator_lines.py interprets the lines). Motion takes real time: each move lasts
as long as its per-axis trapezoid within $110-$112 and $120-$122 (interpolated linearly, a
planner buffer of 15 blocks; a feed hold decelerates for v/a), scaled by `time_scale` (wall
seconds per simulated second: 0.1 runs ten times faster). `G4` answers only once motion has
finished. Step counters survive a soft reset, as on the board. Fault hooks
(`SimulatorFaults`) reproduce what tests need: no banner, error:N on a motion line, an alarm
mid-move, and the port vanishing mid-move.
"""

import collections
import dataclasses
import os
import select
import threading
import time
import tty

from drake_cath.actuation.simulator_lines import PLANNER_BLOCKS, GrblLineInterpreter, _Block

BANNER = "Grbl 1.1h ['$' for help]"
# GRBL 1.1h DEFAULTS_GENERIC, what a freshly flashed board reports.
STOCK_SETTINGS = {0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002,
                  13: 0, 20: 0, 21: 0, 22: 0, 23: 0, 24: 25.0, 25: 500.0, 26: 250, 27: 1.0,
                  30: 1000, 31: 0, 32: 0, 100: 250.0, 101: 250.0, 102: 250.0, 110: 500.0,
                  111: 500.0, 112: 500.0, 120: 10.0, 121: 10.0, 122: 10.0, 130: 200.0,
                  131: 200.0, 132: 200.0}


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
                 faults: SimulatorFaults | None = None):
        self.settings = dict(STOCK_SETTINGS)
        self.settings.update(settings or {})
        self.time_scale = time_scale
        self.faults = faults or SimulatorFaults()
        self.lines_received: list[str] = []
        self._lock = threading.RLock()
        self._steps = [0.0, 0.0, 0.0]  # machine position in steps (fractional while moving)
        self._g54 = [0.0, 0.0, 0.0]
        self._state, self._hold_done, self._critical = "Idle", True, False
        self._motion_lines = 0
        self._reset_parser()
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
        self._write_line(BANNER)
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

    def is_moving(self) -> bool:
        with self._lock:
            return self._current is not None and self._state in ("Run", "Hold") and not (
                self._state == "Hold" and self._hold_done)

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
                ready, _, _ = select.select([fd], [], [], 0.004)
                data = os.read(fd, 4096) if ready else b""
            except (OSError, ValueError):
                data = b""
            with self._lock:
                if self._master is None:
                    break
                for byte in data:
                    self._on_byte(byte)
                self._advance()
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
            self._status_report()
        elif byte == ord("!"):
            if self._state == "Run":
                self._state, self._hold_done = "Hold", False
                self._hold_left_s = self._deceleration_time()
        elif byte == ord("~"):
            if self._state == "Hold" and self._hold_done:
                self._state = "Run" if self._current else "Idle"
        elif byte == 0x18:
            self._soft_reset()
        elif byte == ord("\n"):
            line, self._rx = self._rx, ""
            self._lines.append(line.strip())
        elif byte != ord("\r") and byte < 0x80:
            self._rx += chr(byte)

    # -- motion ----------------------------------------------------------------------------
    def _spu(self, axis: int) -> float:
        return float(self.settings[100 + axis])

    def _offset(self) -> list[float]:
        return [g + o for g, o in zip(self._g54, self._g92)]

    def _advance(self):
        now = time.monotonic()
        dt = (now - self._clock) / self.time_scale
        self._clock = now
        while dt > 0 and self._current is not None and self._state in ("Run", "Hold"):
            if self._state == "Hold":
                if self._hold_done:
                    return
                used = min(dt, self._hold_left_s)
                self._hold_left_s -= used
                self._progress(0.5 * used)  # decelerating: about half the speed on average
                if self._hold_left_s <= 0:
                    self._hold_done = True
                return
            left = max(self._current.duration_s - self._elapsed, 0.0)
            used = min(dt, left)
            dt -= used
            self._progress(used)

    def _progress(self, seconds: float):
        block = self._current
        self._elapsed = min(block.duration_s, self._elapsed + seconds)
        fraction = self._elapsed / block.duration_s if block.duration_s > 0 else 1.0
        if block.fault and fraction >= 0.5:
            self._fire_fault(block)
            return
        self._steps = [s + (t - s) * fraction for s, t in zip(self._block_start, block.target)]
        if fraction >= 1.0:
            self._steps = [float(t) for t in block.target]
            self._start_next_block()

    def _start_next_block(self):
        self._current = self._queue.popleft() if self._queue else None
        self._elapsed = 0.0
        self._block_start = list(self._steps)
        if self._current is None and self._state == "Run":
            self._state = "Idle"
        elif self._current is not None and self._state == "Idle":
            self._state = "Run"

    def _deceleration_time(self) -> float:
        block = self._current
        if block is None or block.duration_s <= 0:
            return 0.0
        times = []
        for axis in range(3):
            distance = abs(block.target[axis] - self._block_start[axis]) / self._spu(axis)
            speed = distance / block.duration_s  # units/s
            times.append(speed / max(float(self.settings[120 + axis]), 1e-9))
        return min(max(times), block.duration_s - self._elapsed)

    def _fire_fault(self, block: _Block):
        block.fault = ""
        if self._closing_fault:
            self._closing_fault = False
            self._running = False
            self._current, self._queue = None, collections.deque()
            self._close_fds()
            return
        self._steps = [float(round(s)) for s in self._steps]
        self._current, self._queue = None, collections.deque()
        self._lines.clear()
        self._state, self._critical = "Alarm", self.faults.alarm_code in (1, 2)
        self._write_line(f"ALARM:{self.faults.alarm_code}")
        if self._critical:
            self._write_line("[MSG:Reset to continue]")

    def _soft_reset(self):
        moving = self._state in ("Run", "Jog") or (self._state == "Hold" and not self._hold_done)
        self._steps = [float(round(s)) for s in self._steps]
        self._current, self._queue = None, collections.deque()
        self._reset_parser()
        self._critical = False
        if moving:
            self._write_line("ALARM:3")
            self._state = "Alarm"
        self._write_line("")
        self._write_line(BANNER)
        if self._state == "Alarm":
            self._write_line("[MSG:'$H'|'$X' to unlock]")
        else:
            self._state, self._hold_done = "Idle", True

    def _reset_parser(self):
        self._absolute, self._inverse_time, self._mm = True, False, True
        self._feed, self._motion_mode = 0.0, 0.0
        self._g92 = [0.0, 0.0, 0.0]
        self._rx = ""
        self._lines = collections.deque()
        self._current, self._queue = None, collections.deque()
        self._elapsed, self._block_start = 0.0, list(self._steps)
        self._sync_wait_s, self._sync_deadline = None, 0.0
        self._status_count = 0
        self._wco_changed = True
        self._closing_fault = False

    def _status_report(self):
        state = self._state
        if state == "Hold":
            state = f"Hold:{0 if self._hold_done else 1}"
        position = [round(s) / self._spu(i) for i, s in enumerate(self._steps)]
        kind = "MPos" if int(self.settings[10]) & 1 else "WPos"  # $10 bit 0
        if kind == "WPos":
            position = [p - o for p, o in zip(position, self._offset())]
        feed = self._current.feed if self._current and self._state == "Run" else 0.0
        fields = [state, f"{kind}:" + ",".join(f"{p:.3f}" for p in position)]
        if int(self.settings[10]) & 2:
            fields.append(f"Bf:{PLANNER_BLOCKS - len(self._queue)},128")
        fields.append(f"FS:{feed:.0f},0")
        self._status_count += 1
        every = 30 if state in ("Run", "Hold:1") else 10
        if self._wco_changed or self._status_count % every == 0:
            fields.append("WCO:" + ",".join(f"{o:.3f}" for o in self._offset()))
            self._wco_changed = False
        self._write_line("<" + "|".join(fields) + ">")
