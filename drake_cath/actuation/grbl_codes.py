"""GRBL 1.1 error and alarm codes, and the typed exceptions the actuation code raises.

The meanings are GRBL 1.1's own (gnea/grbl `doc/csv/error_codes_en_US.csv`,
`alarm_codes_en_US.csv` and `doc/markdown/interface.md`), so an operator reading a message
does not need the firmware documentation at hand.
"""

from drake_cath.core.errors import ActuationError

ERROR_MEANINGS = {
    1: "G-code words consist of a letter and a value; the letter was not found",
    2: "a numeric value format is not valid or an expected value is missing",
    3: "the '$' system command was not recognized or supported",
    4: "a negative value was received for an expected positive value",
    5: "the homing cycle is not enabled via settings",
    6: "the minimum step pulse time must be greater than 3 us",
    7: "an EEPROM read failed; the affected EEPROM was reset and restored to defaults",
    8: "the '$' command cannot be used unless GRBL is IDLE",
    9: "G-code is locked out during the alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "the maximum characters per line were exceeded; the line was not executed",
    12: "the '$' setting value makes the step rate exceed the maximum supported (30 kHz)",
    13: "the safety door was detected as opened and the door state initiated",
    14: "build info or startup line exceeded the EEPROM line length limit; line not stored",
    15: "the jog target exceeds the machine travel; the jog was ignored",
    16: "the jog command has no '=' or contains prohibited G-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid G-code command found in block",
    21: "more than one G-code command from the same modal group found in block",
    22: "the feed rate has not yet been set or is undefined",
    23: "a G-code command in the block requires an integer value",
    24: "more than one G-code command that requires axis words found in block",
    25: "a G-code word was repeated in the block",
    26: "no axis words found in block for a G-code command or modal state that requires them",
    27: "the line number value is invalid",
    28: "a G-code command is missing a required value word (P or L)",
    29: "G59.x work coordinate systems are not supported",
    30: "G53 is only allowed with G0 and G1 motion modes",
    31: "axis words found in block when no command or current modal state uses them",
    32: "G2 and G3 arcs require at least one in-plane axis word",
    33: "the motion command target is invalid",
    34: "the arc radius value is invalid",
    35: "G2 and G3 arcs require at least one in-plane offset word",
    36: "unused value words found in block",
    37: "G43.1 dynamic tool length offset is not assigned to the configured tool length axis",
    38: "the tool number is greater than the maximum supported value",
}

ALARM_MEANINGS = {
    1: "hard limit triggered; machine position is likely lost due to the sudden halt",
    2: "soft limit: the G-code motion target exceeds machine travel; machine position retained",
    3: "reset while in motion; GRBL cannot guarantee position, lost steps are likely",
    4: "probe fail: the probe is not in the expected initial state before the probe cycle",
    5: "probe fail: the probe did not contact the workpiece within the programmed travel",
    6: "homing fail: the active homing cycle was reset",
    7: "homing fail: the safety door was opened during the homing cycle",
    8: "homing fail: pull-off failed to clear the limit switch",
    9: "homing fail: could not find the limit switch within the search distance "
       "(stock homing starts with Z, which this machine lacks)",
    10: "homing fail: the second dual-axis limit switch failed to trigger",
}

# Alarms after which GRBL's step count no longer matches the stage (GRBL 1.1 alarm table).
POSITION_RETAINED_ALARMS = frozenset({2, 4, 5})


class GrblError(ActuationError):
    """GRBL answered a line with `error:N`; the line was discarded and nothing of it ran."""

    def __init__(self, code: int, line: str = "", step: int | None = None):
        self.code, self.line, self.step = code, line, step
        meaning = ERROR_MEANINGS.get(code, "unknown error code (not in GRBL 1.1's table)")
        where = f" at plan step {step}" if step is not None else ""
        super().__init__(f"GRBL rejected '{line}'{where} with error:{code}: {meaning}. "
                         "Fix the cause, then resume with --resume LOG.")


class GrblAlarm(ActuationError):
    """GRBL pushed `ALARM:N`: it stopped and locks out G-code until reset/unlock."""

    def __init__(self, code: int, step: int | None = None):
        self.code, self.step = code, step
        meaning = ALARM_MEANINGS.get(code, "unknown alarm code (not in GRBL 1.1's table)")
        where = f" during plan step {step}" if step is not None else ""
        if self.position_retained:
            fix = "position retained; check the cause, then resume with --resume LOG."
        else:
            fix = ("the stage position is lost: put the stage back at V(0) and resume with "
                   "--resume LOG --rezeroed (see hardware/README.md).")
        super().__init__(f"GRBL ALARM:{code}{where}: {meaning}; {fix}")

    @property
    def position_retained(self) -> bool:
        return self.code in POSITION_RETAINED_ALARMS


class GrblNoBanner(ActuationError):
    """No `Grbl 1.1x ['$' for help]` banner arrived, even after a soft reset."""


class GrblPortLost(ActuationError):
    """The serial port vanished (unplugged, powered down, or closed by the other end)."""


class GrblTimeout(ActuationError):
    """GRBL did not answer within the time a correct controller needs."""


class PlanRefused(ActuationError):
    """A plan (or a command) that the host-side safety checks refuse before any motion."""


class ExecutionInterrupted(ActuationError):
    """The operator interrupted a run (Ctrl-C); the robot was stopped by feed hold + reset."""


def error_meaning(code: int) -> str:
    return ERROR_MEANINGS.get(code, "unknown error code")


def alarm_meaning(code: int) -> str:
    return ALARM_MEANINGS.get(code, "unknown alarm code")
