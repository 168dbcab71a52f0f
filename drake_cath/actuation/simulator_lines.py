"""The line side of the SimulatedGrblController (a simulator, not firmware): GRBL 1.1's `$`
system commands and the G-code subset it interprets, one `ok`/`error:N` per line.

A mixin: it works on the state that SimulatedGrblController (simulator.py) owns.
"""

import dataclasses
import math
import re
import time

from drake_cath.actuation.gcode import axis_time_s

PLANNER_BLOCKS = 15  # usable planner blocks on an Uno
_INTEGER_SETTINGS = {0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 30, 31, 32}
_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")


@dataclasses.dataclass
class _Block:
    target: list[int]  # machine steps
    duration_s: float  # simulated seconds
    feed: float  # units/min, for the FS field
    fault: str = ""  # "alarm" | "close": fires halfway through


class GrblLineInterpreter:
    """Executes received lines; GRBL answers each with exactly one `ok` or `error:N`."""

    def _run_pending_lines(self):
        while self._lines and not self._critical:
            if self._sync_wait_s is not None:  # a G4 waits for motion to finish, then dwells
                if self._current is not None or self._state == "Hold":
                    return
                if self._sync_wait_s > 0:
                    self._sync_deadline = self._clock + self._sync_wait_s * self.time_scale
                    self._sync_wait_s = 0.0
                if self._sync_deadline > time.monotonic():
                    return
                self._sync_wait_s = None
                self._lines.popleft()
                self._write_line("ok")
                continue
            if len(self._queue) >= PLANNER_BLOCKS - 1:
                return  # the planner is full: GRBL stops reading until a block finishes
            line = self._lines[0]
            self.lines_received.append(line)
            reply = self._execute(line)
            if reply is None:  # a dwell: answered once motion is done
                continue
            self._lines.popleft()
            self._write_line(reply)
        if self._critical:
            self._lines.clear()

    def _execute(self, raw: str) -> str | None:
        line = re.sub(r"\(.*?\)|;.*$", "", raw).replace(" ", "").upper()
        if len(raw) > 80:
            return "error:11"
        if not line:
            return "ok"
        if line.startswith("$"):
            return self._system_command(line)
        if self._state == "Alarm":
            return "error:9"
        words = _WORD.findall(line)
        if "".join(l + v for l, v in words) != line:
            return "error:1" if re.search(r"[A-Z](?![-+.\d])", line) else "error:2"
        return self._gcode(words)

    def _system_command(self, line: str) -> str:
        if line == "$":
            self._write_line("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
        elif line == "$$":
            if self._state in ("Run", "Hold"):
                return "error:8"  # GRBL blocks the long printout during a cycle
            for n, v in sorted(self.settings.items()):
                self._write_line(f"${n}={int(v)}" if n in _INTEGER_SETTINGS else f"${n}={v:.3f}")
        elif line == "$#":
            for name, values in (("G54", self._g54), ("G55", [0] * 3), ("G56", [0] * 3),
                                 ("G57", [0] * 3), ("G58", [0] * 3), ("G59", [0] * 3),
                                 ("G28", [0] * 3), ("G30", [0] * 3), ("G92", self._g92)):
                self._write_line(f"[{name}:" + ",".join(f"{v:.3f}" for v in values) + "]")
            self._write_line("[TLO:0.000]")
        elif line == "$G":
            modes = ["G0", "G54", "G17", "G21" if self._mm else "G20",
                     "G90" if self._absolute else "G91", "G93" if self._inverse_time else "G94"]
            self._write_line(f"[GC:{' '.join(modes)} M5 M9 T0 F{self._feed:.0f} S0]")
        elif line == "$I":
            self._write_line("[VER:1.1h.20190825:drake_cath SimulatedGrblController]")
            self._write_line("[OPT:V,15,128]")
        elif line == "$N":
            self._write_line("$N0=")
            self._write_line("$N1=")
        elif line == "$X":
            if self._state == "Alarm":
                self._state = "Idle"
                self._write_line("[MSG:Caution: Unlocked]")
        elif line == "$H":
            if not self.settings[22]:
                return "error:5"
            self._state = "Alarm"  # stock homing starts with Z, which this machine lacks
            self._write_line("ALARM:9")
        elif match := re.fullmatch(r"\$(\d+)=([-+]?(?:\d+\.?\d*|\.\d+))", line):
            number, value = int(match.group(1)), float(match.group(2))
            if number not in self.settings:
                return "error:3"
            if self._state not in ("Idle", "Alarm"):
                return "error:8"
            if value < 0:
                return "error:4"
            if number == 0 and value < 3:
                return "error:6"
            self.settings[number] = value
        else:
            return "error:3"
        return "ok"

    def _gcode(self, words: list[tuple[str, str]]) -> str | None:
        seen, g_codes, values = set(), [], {}
        for letter, value in words:
            if letter == "G":
                g_codes.append(float(value))
                continue
            if letter in seen:
                return "error:25"
            seen.add(letter)
            values[letter] = float(value)
        motion, mode_groups = None, {}
        for g in g_codes:
            group = {0: "motion", 1: "motion", 4: "dwell", 10: "dwell", 20: "units",
                     21: "units", 54: "wcs", 90: "distance", 91: "distance", 93: "feed",
                     94: "feed"}.get(g)
            if group is None:
                return "error:20"
            if group in mode_groups:
                return "error:21"
            mode_groups[group] = g
        for letter in values:
            if letter not in "FXYZPLNMS":
                return "error:20"
        if "M" in values and values["M"] not in (0, 2, 30):
            return "error:20"
        self._mm = {20: False, 21: True}.get(mode_groups.get("units"), self._mm)
        self._absolute = {90: True, 91: False}.get(mode_groups.get("distance"), self._absolute)
        self._inverse_time = {93: True, 94: False}.get(mode_groups.get("feed"), self._inverse_time)
        if "F" in values:
            self._feed = values["F"]
        axes = [values.get(a) for a in "XYZ"]
        scale = 1.0 if self._mm else 25.4
        if mode_groups.get("dwell") == 4:
            if "P" not in values:
                return "error:28"
            self._sync_wait_s = max(values["P"], 0.0)
            return None
        if mode_groups.get("dwell") == 10:
            return self._set_offsets(values, axes, scale)
        motion = mode_groups.get("motion", getattr(self, "_motion_mode", 0.0))
        self._motion_mode = motion
        if all(a is None for a in axes):
            return "ok"
        return self._queue_move(motion, axes, values, scale)

    def _set_offsets(self, values, axes, scale) -> str:
        if values.get("L") not in (2, 20) or values.get("P", 1) not in (0, 1):
            return "error:20"
        for i, a in enumerate(axes):
            if a is None:
                continue
            if values["L"] == 2:
                self._g54[i] = a * scale
            else:  # L20: the current (parser) position becomes `a` in work coordinates
                self._g54[i] = self._parser_target[i] / self._spu(i) - a * scale - self._g92[i]
        self._wco_changed = True
        return "ok"

    @property
    def _parser_target(self) -> list[float]:
        if self._queue:
            return list(self._queue[-1].target)
        return list(self._current.target) if self._current else list(self._steps)

    def _queue_move(self, motion, axes, values, scale) -> str:
        if motion == 1 and self._inverse_time and "F" not in values:
            return "error:22"
        if motion == 1 and not self._inverse_time and self._feed <= 0:
            return "error:22"
        start = self._parser_target
        offset = self._offset()
        target = []
        for i, a in enumerate(axes):
            here = start[i] / self._spu(i)
            if a is None:
                units = here
            elif self._absolute:
                units = a * scale + offset[i]
            else:
                units = here + a * scale
            target.append(round(units * self._spu(i)))
        self._motion_lines += 1
        fault = self._take_fault(self._motion_lines)
        if fault == "error":
            return f"error:{self.faults.error_code}"
        distances = [abs(t - s) / self._spu(i) for i, (t, s) in enumerate(zip(target, start))]
        if not any(distances):
            return "ok"  # GRBL drops zero-length blocks
        length = math.sqrt(sum(d * d for d in distances))
        if motion == 0:
            minutes = 0.0
        elif self._inverse_time:
            minutes = 1.0 / self._feed
        else:
            minutes = length / self._feed
        duration = 0.0
        for i, d in enumerate(distances):  # each axis within its $11x rate and $12x accel
            rate = min(d / minutes if minutes > 0 else math.inf, float(self.settings[110 + i]))
            duration = max(duration, axis_time_s(d, rate, float(self.settings[120 + i])) if d else 0)
        block = _Block(target=target, duration_s=duration, feed=length / max(duration / 60, 1e-9))
        if fault:
            block.fault = fault
            self._closing_fault = fault == "close"
        self._queue.append(block)
        if self._current is None:
            self._start_next_block()
        return "ok"

    def _take_fault(self, number: int) -> str:
        f = self.faults
        if f.error_on_motion_line == number:
            f.error_on_motion_line = None
            return "error"
        if f.alarm_on_motion_line == number:
            f.alarm_on_motion_line = None
            return "alarm"
        if f.close_on_motion_line == number:
            f.close_on_motion_line = None
            return "close"
        return ""
