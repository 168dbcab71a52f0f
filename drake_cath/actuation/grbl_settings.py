"""GRBL settings files (`hardware/*.grbl.txt`, one per board) and their agreement with the robot.

A board's `$100`-`$102` steps/unit must be its axes' drive trains' (core.robot), or a stage
moves wrongly; `$20` soft limits must be off, because they would also clamp a rotary axis (the
host enforces the travel instead).
"""

import math
import re
from pathlib import Path

from drake_cath.core.errors import ConfigError
from drake_cath.core.robot import Controller, Robot, load_robot

# GRBL prints `$x=val` settings with 3 decimals (N_DECIMAL_SETTINGVALUE), so a read-back
# can only be compared to that precision.
GRBL_PRINT_RESOLUTION = 1e-3


def load_checked_robot(path) -> Robot:
    """The robot, with every board's settings file checked against its axes."""
    robot = load_robot(path)
    for controller in robot.controllers:
        check_settings_file_matches(robot, controller)
    return robot


def controller_settings(robot: Robot, controller: Controller) -> dict[int, float]:
    return read_settings_file(robot.settings_path(controller))


def check_settings_file_matches(robot: Robot, controller: Controller):
    path = robot.settings_path(controller)
    settings = read_settings_file(path)
    for axis in controller.axes:
        number = 100 + axis.settings_index
        what = f"{axis.grbl_axis} steps/{axis.unit}"
        derived = axis.steps_per_unit
        if number not in settings:
            raise ConfigError(f"{path}: lacks ${number} ({what}); add "
                              f"${number}={derived:.7f}.")
        if not math.isclose(settings[number], derived, rel_tol=1e-6):
            raise ConfigError(f"{path}: ${number}={settings[number]} but the robot {robot.path} "
                              f"gives {derived:.7f} {what} ({axis.describe()}); fix one of them.")
    if settings.get(20, 0.0) != 0.0:
        raise ConfigError(f"{path}: $20 must be 0: GRBL soft limits would also clamp a rotary "
                          "axis; the host enforces the stage travel.")


_SETTING_LINE = re.compile(r"^\$(\d+)\s*=\s*([-+]?\d+(?:\.\d*)?)$")


def read_settings_file(path) -> dict[int, float]:
    """Parses `$N=value` lines; `;` and `#` start comments."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"GRBL settings file not found: {path}")
    settings = {}
    for number, raw in enumerate(path.read_text().splitlines(), start=1):
        line = re.split(r"[;#]", raw, maxsplit=1)[0].strip()
        if not line:
            continue
        match = _SETTING_LINE.match(line)
        if not match:
            raise ConfigError(f"{path}:{number}: '{raw.strip()}' is not a `$N=value` line.")
        settings[int(match.group(1))] = float(match.group(2))
    return settings


def read_settings_comments(path) -> dict[int, str]:
    """The comment after each `$N=value` line: what the setting is for and its arithmetic."""
    comments = {}
    for raw in Path(path).read_text().splitlines():
        match = re.match(r"^\s*\$(\d+)\s*=\s*\S+\s*[;#]\s*(.*)$", raw)
        if match:
            comments[int(match.group(1))] = match.group(2).strip()
    return comments


def setting_matches(wanted: float, actual: float) -> bool:
    return abs(wanted - actual) <= 0.5 * GRBL_PRINT_RESOLUTION + 1e-9 * max(1.0, abs(wanted))


def settings_mismatches(wanted: dict[int, float], actual: dict[int, float]
                        ) -> list[tuple[int, float, float | None]]:
    """(number, wanted, actual or None if absent) for every wanted setting that differs."""
    return [(n, w, actual.get(n)) for n, w in sorted(wanted.items())
            if n not in actual or not setting_matches(w, actual[n])]


def format_setting(value: float) -> str:
    """All digits, as `$101=1.3333333` must be entered (GRBL stores what it is sent)."""
    return f"{value:.7f}".rstrip("0").rstrip(".") if value != int(value) else str(int(value))
