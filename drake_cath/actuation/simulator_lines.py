"""The line side of the SimulatedGrblController (a simulator, not firmware): GRBL 1.1h's `$`
system commands (system.c `system_execute_line`), `$J=` jogs (gcode.c and jog.c) and the
G-code subset it interprets, one `ok`/`error:N` per line (protocol.c `protocol_main_loop`).

A mixin: it works on the state that SimulatedGrblController (simulator.py) owns. A line that
must wait (a motion line for a free planner block, as motion_control.c `mc_line` waits; G4 and
G10 for the planner to empty, `protocol_buffer_synchronize`) becomes a continuation that the
main loop retries until it answers.
"""

import re
import time
from typing import Callable

from drake_cath.actuation.simulator_motion import PLANNER_BLOCKS, plan_block

LINE_BUFFER_SIZE = 80  # protocol.c: a line keeps at most 79 characters
_INTEGER_SETTINGS = {0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 32}  # uint8 in EEPROM
_ZERO_DECIMAL_SETTINGS = {30, 31}  # printed with N_DECIMAL_RPMVALUE = 0
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")
_GRBL_VALUE_LETTERS = set("FIJKLNPRSTXYZ")  # gcode.c: other letters are error:20
_GROUPS = {0: "motion", 1: "motion", 4: "non_modal", 10: "non_modal", 20: "units",
           21: "units", 54: "wcs", 90: "distance", 91: "distance", 93: "feed", 94: "feed"}
_JOG_GROUPS = {20: "units", 21: "units", 53: "non_modal", 90: "distance", 91: "distance"}
HELP = "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]"

Reply = str | Callable[[], str | None]


def parse_words(line: str) -> list[tuple[str, str]] | str:
    """gcode.c's word loop: a letter, then a number (error:1 without the letter, error:2
    without the number)."""
    words, pos = [], 0
    while pos < len(line):
        if not "A" <= line[pos] <= "Z":
            return "error:1"
        number = _NUMBER.match(line, pos + 1)
        if number is None:
            return "error:2"
        words.append((line[pos], number.group()))
        pos = number.end()
    return words


def clean_line(raw: str) -> str:
    """protocol.c's filtering: no whitespace or control characters, no `(...)` or `;` comments,
    no block delete `/`, upper case."""
    out, paren, semicolon = [], False, False
    for c in raw:
        if semicolon:
            continue
        if paren:
            paren = c != ")"
        elif c <= " " or c == "/":
            continue
        elif c == "(":
            paren = True
        elif c == ";":
            semicolon = True
        else:
            out.append(c.upper())
    return "".join(out)


class GrblLineInterpreter:
    """Executes received lines; GRBL answers each with exactly one `ok` or `error:N`."""

    def _reset_parser(self):
        """gcode.c gc_init: parser modes to their defaults and G92 cleared (G54 is EEPROM)."""
        self._absolute, self._inverse_time, self._mm = True, False, True
        self._feed, self._motion_mode = 0.0, 0.0
        self._g92 = [0.0, 0.0, 0.0]
        # gc_init zeroes the modal state and mc_reset switches the outputs off: spindle M5
        # at S0, flood coolant M9.
        self._spindle, self._spindle_speed, self._flood = 5, 0.0, False

    def _suspended(self) -> bool:
        """protocol.c protocol_exec_rt_suspend: a hold or jog cancel blocks the main program."""
        return self._state == "Hold" or self._jog_cancel

    def _run_pending_lines(self):
        while self._lines and not self._suspended():
            if self._continuation is None:
                raw = self._lines[0]
                self.lines_received.append(raw.strip())
                reply = self._execute(raw)
                if isinstance(reply, str):
                    self._lines.popleft()
                    self._write_line(reply)
                    continue
                self._continuation, self._head_started = reply, True
            reply = self._continuation()
            if reply is None:
                return
            self._continuation, self._head_started = None, False
            self._lines.popleft()
            self._write_line(reply)

    def _execute(self, raw: str) -> Reply:
        line = clean_line(raw)
        if len(line) >= LINE_BUFFER_SIZE:
            return "error:11"
        if not line:
            return "ok"
        if line.startswith("$"):
            return self._system_command(line)
        if self._state in ("Alarm", "Jog"):
            return "error:9"
        words = parse_words(line)
        return words if isinstance(words, str) else self._gcode(words)

    # -- $ commands ----------------------------------------------------------------------
    def _system_command(self, line: str) -> Reply:
        if line == "$":
            self._write_line(HELP)
            return "ok"
        kind = line[1]
        if kind == "J":
            if self._state not in ("Idle", "Jog"):
                return "error:8"
            return self._jog(line[3:]) if line[2:3] == "=" else "error:3"
        if kind in "$GCX":
            if len(line) != 2 or kind == "C":  # `$C` check mode is not simulated
                return "error:3"
            if kind == "$":
                if self._state in ("Run", "Hold"):
                    return "error:8"  # system.c: the long printout is blocked during a cycle
                self._report_settings()
            elif kind == "G":
                self._report_modes()
            elif self._state == "Alarm":
                self._state = "Idle"
                self._write_line("[MSG:Caution: Unlocked]")
            return "ok"
        if self._state not in ("Idle", "Alarm"):
            return "error:8"
        if line == "$#":
            self._report_offsets()
        elif line == "$H":
            if not self.settings[22]:
                return "error:5"
            self._state = "Alarm"  # stock homing starts with Z, which this machine lacks
            self._write_line("ALARM:9")
        elif line == "$I":
            self._write_line("[VER:1.1h.20190830:drake_cath SimulatedGrblController]")
            self._write_line(f"[OPT:V,{PLANNER_BLOCKS},128]")
        elif line == "$N":
            self._write_line("$N0=")
            self._write_line("$N1=")
        elif kind.isdigit() or kind == ".":
            return self._store_setting(line)
        else:
            return "error:3"  # `$Nx=`, `$SLP`, `$RST=`, `$I=` are not simulated
        return "ok"

    def _store_setting(self, line: str) -> str:
        """system.c, then settings.c settings_store_global_setting."""
        match = re.fullmatch(r"\$(\d+\.?\d*)=([-+]?(?:\d+\.?\d*|\.\d+))?(.*)", line)
        if match is None:
            return "error:3"
        if match.group(2) is None:
            return "error:2"
        number, value = float(match.group(1)), float(match.group(2))
        if match.group(3) or number > 255:
            return "error:3"
        number = int(number)
        if value < 0 or match.group(2).startswith("-"):
            return "error:4"
        if number not in self.settings:
            return "error:3"
        if number in _INTEGER_SETTINGS:
            value = int(value)
        if number == 0 and value < 3:
            return "error:6"
        if number == 20 and value and not self.settings[22]:
            return "error:10"
        self.settings[number] = value
        return "ok"

    def _report_settings(self):
        for n, v in sorted(self.settings.items()):
            if n in _INTEGER_SETTINGS:
                self._write_line(f"${n}={int(v)}")
            elif n in _ZERO_DECIMAL_SETTINGS:
                self._write_line(f"${n}={v:.0f}")
            else:
                self._write_line(f"${n}={v:.3f}")

    def _report_offsets(self):
        """report.c report_ngc_parameters."""
        zero = [0.0, 0.0, 0.0]
        for name, values in (("G54", self._g54), ("G55", zero), ("G56", zero), ("G57", zero),
                             ("G58", zero), ("G59", zero), ("G28", zero), ("G30", zero),
                             ("G92", self._g92)):
            self._write_line(f"[{name}:" + ",".join(f"{v + 0.0:.3f}" for v in values) + "]")
        self._write_line("[TLO:0.000]")
        self._write_line("[PRB:0.000,0.000,0.000:0]")

    def _report_modes(self):
        modes = [f"G{self._motion_mode:.0f}", "G54", "G17", "G21" if self._mm else "G20",
                 "G90" if self._absolute else "G91", "G93" if self._inverse_time else "G94"]
        self._write_line(f"[GC:{' '.join(modes)} M{self._spindle} M{8 if self._flood else 9} T0 "
                         f"F{self._feed:.0f} S{self._spindle_speed:.0f}]")

    def accessory_letters(self) -> str:
        """report.c's `|A:` letters: S (M3) or C (M4) while the spindle PWM is on (S > 0 with
        the stock VARIABLE_SPINDLE), F while the flood coolant is on."""
        on = self._spindle in (3, 4) and self._spindle_speed > 0
        return ("S" if on and self._spindle == 3 else "C" if on else "") + \
            ("F" if self._flood else "")

    # -- jogs ----------------------------------------------------------------------------
    def _jog(self, body: str) -> Reply:
        """gcode.c with GC_PARSER_JOG_MOTION, then jog.c jog_execute: a G1 at F units/min that
        leaves the parser's modes as they were."""
        words = parse_words(body)
        if isinstance(words, str):
            return words
        groups, values, disallowed = {}, {}, False
        for letter, text in words:
            if letter == "G":
                group = _JOG_GROUPS.get(float(text))
                if group is None:
                    if float(text) not in _GROUPS:
                        return "error:20"
                    disallowed, group = True, _GROUPS[float(text)]
                if group in groups:
                    return "error:21"
                groups[group] = float(text)
            elif letter == "M":
                disallowed = True
            elif letter not in _GRBL_VALUE_LETTERS:
                return "error:20"
            elif letter in values:
                return "error:25"
            else:
                values[letter] = float(text)
        if "F" not in values:
            return "error:22"
        if set(values) - set("FXYZN"):
            return "error:36"
        if disallowed:
            return "error:16"
        scale = 25.4 if groups.get("units", 21.0 if self._mm else 20.0) == 20 else 1.0
        incremental = groups.get("distance", 90.0 if self._absolute else 91.0) == 91
        machine = groups.get("non_modal") == 53
        start = self._parser_target
        offset = [0.0, 0.0, 0.0] if machine else self._offset()
        target = []
        for i, a in enumerate(values.get(k) for k in "XYZ"):
            here = start[i] / self._spu(i)
            units = here if a is None else (here + a * scale if incremental else
                                            a * scale + offset[i])
            target.append(round(units * self._spu(i)))
        block = plan_block(tuple(start), tuple(target), self.settings,
                           feed_per_min=values["F"] * scale)
        if block is None:
            return "ok"
        block.jog = True
        return self._when_planner_has_room(block)

    # -- G-code --------------------------------------------------------------------------
    def _gcode(self, words: list[tuple[str, str]]) -> Reply:
        seen, g_codes, m_codes, values = set(), [], [], {}
        for letter, value in words:
            if letter == "G":
                g_codes.append(float(value))
                continue
            if letter == "M":
                m_codes.append(float(value))
                continue
            if letter in seen:
                return "error:25"
            seen.add(letter)
            values[letter] = float(value)
        mode_groups = {}
        for g in g_codes:
            group = _GROUPS.get(g)
            if group is None:
                return "error:20"
            if group in mode_groups:
                return "error:21"
            mode_groups[group] = g
        for letter in values:
            if letter not in "FXYZPLNMS":
                return "error:20"
        accessories = {}  # gcode.c: modal group 7 (spindle M3 M4 M5), 8 (coolant M8 M9)
        for m in m_codes:
            group = "spindle" if m in (3, 4, 5) else "coolant" if m in (8, 9) else \
                "stop" if m in (0, 2, 30) else None
            if group is None:  # M7 too: ENABLE_M7 is off in the stock config.h
                return "error:20"
            if group in accessories:
                return "error:21"
            accessories[group] = int(m)
        accessories.pop("stop", None)
        if "S" in values and values["S"] < 0:
            return "error:4"
        if accessories or ("S" in values and values["S"] != self._spindle_speed):
            return self._with_accessories(accessories, values.get("S"),
                                          lambda: self._gcode_modes(mode_groups, values))
        return self._gcode_modes(mode_groups, values)

    def _with_accessories(self, accessories: dict, speed, then: Callable[[], Reply]) -> Reply:
        """spindle_sync / coolant_sync: the planner empties first (protocol_buffer_synchronize),
        then the outputs switch and the next status report shows them (report_ovr_counter =
        0); the rest of the line follows."""
        rest = []

        def attempt():
            if not rest:
                if self._planner or self._state in ("Run", "Jog"):
                    return None
                if speed is not None:
                    self._spindle_speed = speed
                self._spindle = accessories.get("spindle", self._spindle)
                if "coolant" in accessories:
                    self._flood = accessories["coolant"] == 8
                self._ovr_counter = 0
                rest.append(then())
            reply = rest[0]
            return reply if isinstance(reply, str) else reply()
        return attempt

    def _gcode_modes(self, mode_groups: dict, values: dict) -> Reply:
        self._mm = {20: False, 21: True}.get(mode_groups.get("units"), self._mm)
        self._absolute = {90: True, 91: False}.get(mode_groups.get("distance"), self._absolute)
        self._inverse_time = {93: True, 94: False}.get(mode_groups.get("feed"), self._inverse_time)
        if "F" in values:
            self._feed = values["F"]
        axes = [values.get(a) for a in "XYZ"]
        scale = 1.0 if self._mm else 25.4
        if mode_groups.get("non_modal") == 4:
            if "P" not in values:
                return "error:28"
            return self._when_planner_empty(self._dwell(max(values["P"], 0.0)))
        if mode_groups.get("non_modal") == 10:
            if values.get("L") not in (2, 20) or values.get("P", 1) not in (0, 1):
                return "error:20"
            # settings.c settings_write_coord_data: the EEPROM write waits for the planner.
            return self._when_planner_empty(lambda: self._set_offsets(values, axes, scale))
        motion = mode_groups.get("motion", self._motion_mode)
        self._motion_mode = motion
        if all(a is None for a in axes):
            return "ok"
        return self._queue_move(motion, axes, values, scale)

    def _dwell(self, seconds: float) -> Callable[[], str | None]:
        deadline = []

        def dwell():
            if not deadline:
                deadline.append(time.monotonic() + seconds * self.time_scale)
            return "ok" if time.monotonic() >= deadline[0] else None
        return dwell

    def _when_planner_empty(self, then: Callable[[], str | None]) -> Callable[[], str | None]:
        """protocol.c protocol_buffer_synchronize: every queued motion finishes first."""
        def attempt():
            if self._planner or self._state in ("Run", "Jog"):
                return None
            return then()
        return attempt

    def _when_planner_has_room(self, block) -> Callable[[], str | None]:
        """motion_control.c mc_line: the line's `ok` waits for a free planner block."""
        def attempt():
            if len(self._planner) >= PLANNER_BLOCKS:
                return None
            self._queue_block(block)
            return "ok"
        return attempt

    def _set_offsets(self, values, axes, scale) -> str:
        for i, a in enumerate(axes):
            if a is None:
                continue
            if values["L"] == 2:
                self._g54[i] = a * scale
            else:  # L20: the current (parser) position becomes `a` in work coordinates
                self._g54[i] = self._parser_target[i] / self._spu(i) - a * scale - self._g92[i]
        self._wco_counter = 0  # system.c system_flag_wco_change
        return "ok"

    @property
    def _parser_target(self) -> list[float]:
        """The planner's position: the last queued target, else where the machine stands."""
        if self._planner:
            return list(self._planner[-1].target)
        return [round(s) for s in self._steps]

    def _queue_move(self, motion, axes, values, scale) -> Reply:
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
        block = plan_block(tuple(start), tuple(target), self.settings,
                           feed_per_min=None if motion == 0 else self._feed,
                           inverse_time=self._inverse_time)
        if block is None:
            return "ok"  # planner.c: a block without steps is dropped
        if fault:
            block.fault = fault
            self._closing_fault = fault == "close"
        return self._when_planner_has_room(block)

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
