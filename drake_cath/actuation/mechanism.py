"""The actuator mechanism (YAML in `hardware/`) and the GRBL settings file that matches it.

The mechanism YAML holds the mechanical facts (lead, gear teeth, microstepping, stage travel)
and the host-side limits (feeds, per-step increments, rotation range); steps/mm and
steps/degree are derived from them and must agree with the `$100`/`$101` lines of the
settings file. Units here are the edge units of G-code: mm, degrees, minutes, seconds.
"""

import dataclasses
import math
import re
from pathlib import Path

from drake_cath.core.config import REQUIRED, check_positive, load_typed
from drake_cath.core.errors import ConfigError
from drake_cath.core.paths import HARDWARE_DIR

REPO_HARDWARE_DIR = HARDWARE_DIR
DEFAULT_MECHANISM = "hardware/paper_actuator.yaml"

# GRBL prints `$x=val` settings with 3 decimals (N_DECIMAL_SETTINGVALUE), so a read-back
# can only be compared to that precision.
GRBL_PRINT_RESOLUTION = 1e-3


@dataclasses.dataclass
class InsertionAxis:
    """Linear stage that pushes the tool through the introducer."""
    grbl_axis: str = "X"
    lead_mm: float = REQUIRED  # carriage travel per screw revolution (T6x1: 1 mm)
    motor_full_steps_per_rev: int = 200
    microstepping: int = 16
    stage_travel_mm: float = REQUIRED  # usable carriage travel, 0..stage_travel_mm
    # Where the carriage sits when the operator zeroes the robot at the plan's V(0).
    stage_position_at_start_mm: float = 0.0
    feed_mm_min: float = REQUIRED  # speed used to execute plan steps
    max_feed_mm_min: float = REQUIRED  # hard host-side limit
    acceleration_mm_s2: float = REQUIRED
    max_step_mm: float = REQUIRED  # largest insertion change allowed in one plan step

    @property
    def steps_per_mm(self) -> float:
        return self.motor_full_steps_per_rev * self.microstepping / self.lead_mm

    @property
    def resolution_mm(self) -> float:
        return 1.0 / self.steps_per_mm


@dataclasses.dataclass
class RotationAxis:
    """Motor gear driving a gear clamped on the tool: tool turns = motor turns * motor/tool teeth."""
    grbl_axis: str = "Y"
    motor_full_steps_per_rev: int = 200
    microstepping: int = 16
    motor_gear_teeth: int = REQUIRED
    tool_gear_teeth: int = REQUIRED
    feed_deg_min: float = REQUIRED
    max_feed_deg_min: float = REQUIRED
    acceleration_deg_s2: float = REQUIRED
    max_step_deg: float = REQUIRED  # largest rotation change allowed in one plan step
    rotation_limit_deg: float = REQUIRED  # |rotation from V(0)| allowed (wire torsion)

    @property
    def steps_per_deg(self) -> float:
        tool_deg_per_motor_rev = 360.0 * self.motor_gear_teeth / self.tool_gear_teeth
        return self.motor_full_steps_per_rev * self.microstepping / tool_deg_per_motor_rev

    @property
    def resolution_deg(self) -> float:
        return 1.0 / self.steps_per_deg


@dataclasses.dataclass
class Mechanism:
    name: str = ""
    # Which plan tool the robot drives (plan tools are innermost first: 0 is the guidewire).
    actuated_tool_index: int = 0
    insertion: InsertionAxis = dataclasses.field(default_factory=InsertionAxis)
    rotation: RotationAxis = dataclasses.field(default_factory=RotationAxis)
    grbl_settings_file: str = "grbl_settings.txt"  # relative to the mechanism YAML
    max_step_rate_hz: float = 30000.0  # GRBL's step ceiling on a 16 MHz Uno
    source: str = ""
    path: str = ""  # filled by load_mechanism

    def settings_path(self) -> Path:
        return Path(self.path).parent / self.grbl_settings_file

    def grbl_settings(self) -> dict[int, float]:
        return read_settings_file(self.settings_path())


def resolve_mechanism_path(path=DEFAULT_MECHANISM) -> Path:
    """`path` as given, else relative to the repository's `hardware/` (installed checkouts)."""
    path = Path(path)
    if path.is_file():
        return path
    fallback = REPO_HARDWARE_DIR / path.name
    return fallback if fallback.is_file() else path


def load_mechanism(path=DEFAULT_MECHANISM) -> Mechanism:
    path = resolve_mechanism_path(path)
    m = load_typed(Mechanism, path, what="mechanism")
    m.path = str(path)
    where = str(path)
    ins, rot = m.insertion, m.rotation
    check_positive(where, lead_mm=ins.lead_mm, stage_travel_mm=ins.stage_travel_mm,
                   feed_mm_min=ins.feed_mm_min, max_feed_mm_min=ins.max_feed_mm_min,
                   acceleration_mm_s2=ins.acceleration_mm_s2, max_step_mm=ins.max_step_mm,
                   motor_gear_teeth=rot.motor_gear_teeth, tool_gear_teeth=rot.tool_gear_teeth,
                   feed_deg_min=rot.feed_deg_min, max_feed_deg_min=rot.max_feed_deg_min,
                   acceleration_deg_s2=rot.acceleration_deg_s2, max_step_deg=rot.max_step_deg,
                   rotation_limit_deg=rot.rotation_limit_deg)
    if (ins.grbl_axis, rot.grbl_axis) != ("X", "Y"):
        raise ConfigError(f"{where}: insertion must be GRBL axis X and rotation axis Y "
                          f"(got {ins.grbl_axis}, {rot.grbl_axis}); rewire to X/Y.")
    if not 0.0 <= ins.stage_position_at_start_mm <= ins.stage_travel_mm:
        raise ConfigError(f"{where}: stage_position_at_start_mm={ins.stage_position_at_start_mm} "
                          f"is outside the stage travel 0..{ins.stage_travel_mm} mm.")
    for axis, feed, max_feed in (("insertion", ins.feed_mm_min, ins.max_feed_mm_min),
                                 ("rotation", rot.feed_deg_min, rot.max_feed_deg_min)):
        if feed > max_feed:
            raise ConfigError(f"{where}: {axis} feed {feed} exceeds its max feed {max_feed}; "
                              "lower the feed.")
    check_settings_file_matches(m)
    return m


def check_settings_file_matches(m: Mechanism):
    """The settings file's steps/unit must be the mechanism's, or the stage moves wrongly."""
    settings = m.grbl_settings()
    for number, derived, what in ((100, m.insertion.steps_per_mm, "X steps/mm"),
                                  (101, m.rotation.steps_per_deg, "Y steps/degree")):
        if number not in settings:
            raise ConfigError(f"{m.settings_path()}: lacks ${number} ({what}); add "
                              f"${number}={derived:.7f}.")
        if not math.isclose(settings[number], derived, rel_tol=1e-6):
            raise ConfigError(f"{m.settings_path()}: ${number}={settings[number]} but the "
                              f"mechanism {m.path} gives {derived:.7f} {what}; fix one of them.")
    if settings.get(20, 0.0) != 0.0:
        raise ConfigError(f"{m.settings_path()}: $20 must be 0: GRBL soft limits would also "
                          "clamp the rotary Y axis; the host enforces the stage travel.")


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
