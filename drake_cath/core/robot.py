"""A robot (YAML in `hardware/`): the GRBL controllers that drive the tools, as data.

Each controller is a GRBL 1.1 board on its own serial port. Each of its axes (X, Y, Z) drives
one degree of freedom of one tool, its insertion or its rotation, through a drive train: a
lead screw (insertion) or a gear pair (rotation), a stepper's full steps per revolution and
its driver's microstepping, which give steps/mm or steps/degree. The host-side limits
(travel, feeds, acceleration, the largest change per plan step) sit beside them. Units are
G-code's: mm, degrees, minutes, seconds. The planner reads a robot's degrees of freedom
(planning), the executor its axes (actuation).
"""

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Optional, Union

from drake_cath.core.config import REQUIRED, check_positive, load_typed
from drake_cath.core.errors import ConfigError
from drake_cath.core.paths import HARDWARE_DIR

INSERTION, ROTATION = "insertion", "rotation"
DOF_KINDS = (INSERTION, ROTATION)
GRBL_AXES = ("X", "Y", "Z")  # GRBL 1.1 on an Uno drives three axes
DEFAULT_ROBOT = "hardware/paper_guidewire_robot.yaml"


@dataclasses.dataclass
class LeadScrew:
    """A stage whose carriage advances `lead_mm` per screw (motor) revolution."""
    lead_mm: float = REQUIRED

    def units_per_motor_rev(self) -> float:
        return self.lead_mm


@dataclasses.dataclass
class GearPair:
    """A motor gear driving a gear clamped on the tool: tool turns = motor turns x motor/tool
    teeth."""
    motor_gear_teeth: int = REQUIRED
    tool_gear_teeth: int = REQUIRED

    def units_per_motor_rev(self) -> float:
        return 360.0 * self.motor_gear_teeth / self.tool_gear_teeth


@dataclasses.dataclass
class DriveLimit:
    """The largest push (insertion) or torque (rotation) the axis can give the tool, from the
    motor's holding torque through the drive train: a lead screw gives F = 2π T η / lead, a
    gear pair T_tool = T η · tool teeth / motor teeth, T = usable_fraction × holding torque
    (a stepper's torque while stepping is below its holding torque)."""
    motor: str = ""  # the motor and its datasheet
    holding_torque_Nm: float = REQUIRED
    drive_efficiency: float = REQUIRED  # η of the screw or gears
    usable_fraction: float = 0.5
    source: str = ""


# GRBL 1.1h's accessory outputs with its stock config.h: M8/M9 the flood coolant pin (Uno A3, the
# CNC Shield's CoolEn), M3/M4/M5 the spindle (VARIABLE_SPINDLE: PWM on D11, on only with S > 0).
# M7 (mist, A4) exists only with ENABLE_M7, which config.h leaves commented out: error:20.
ACCESSORY_OUTPUTS = {"M8": "coolant", "M9": "coolant", "M3": "spindle", "M4": "spindle",
                     "M5": "spindle"}


@dataclasses.dataclass
class Regrip:
    """The clutch of an insertion axis: a clamp at the introducer holds the tool while the
    stage travels back with its gripper open, then the gripper takes the tool again, so the
    tool's insertion is bounded by `max_insertion_mm`, not by the stage's travel. Each switch
    is one GRBL accessory line, followed by a `G4 P settle_s` dwell for the solenoid."""
    clamp_on: str = "M8"
    clamp_off: str = "M9"
    gripper_open: str = "M3 S1000"
    gripper_close: str = "M5"
    settle_s: float = REQUIRED
    max_insertion_mm: float = REQUIRED  # the tool's deepest insertion from the introducer
    return_feed_per_min: Optional[float] = None  # the stage's travel back (None: max feed)
    source: str = ""

    def lines(self) -> tuple[str, ...]:
        return (self.clamp_on, self.clamp_off, self.gripper_open, self.gripper_close)

    def settle_line(self) -> str:
        return f"G4 P{self.settle_s:g}"


@dataclasses.dataclass
class Axis:
    """One GRBL axis driving one degree of freedom, in mm (insertion) or degrees (rotation)."""
    grbl_axis: str = "X"
    tool: str = ""  # the tool's name, as the scenario and the plan name it
    dof: str = INSERTION  # insertion | rotation
    drive: Union[LeadScrew, GearPair] = dataclasses.field(default_factory=LeadScrew)
    motor_full_steps_per_rev: int = 200
    microstepping: int = 16
    # insertion: the carriage's usable travel 0..travel mm; rotation: |turn from V(0)| allowed.
    travel: float = REQUIRED
    # insertion: where the carriage sits when the operator zeroes the robot at V(0) (mm).
    position_at_start: float = 0.0
    feed_per_min: float = REQUIRED  # speed used to execute plan steps
    max_feed_per_min: float = REQUIRED  # hard host-side limit
    acceleration_per_s2: float = REQUIRED
    max_step: float = REQUIRED  # largest change of this degree of freedom in one plan step
    # The force or torque limit (None: not given; the planner's force check needs it).
    limit: Optional[DriveLimit] = None
    # insertion only: the re-grip clutch (None: the tool's insertion stays within the travel).
    regrip: Optional[Regrip] = None

    @property
    def unit(self) -> str:
        return "mm" if self.dof == INSERTION else "deg"

    @property
    def steps_per_unit(self) -> float:
        return self.motor_full_steps_per_rev * self.microstepping / \
            self.drive.units_per_motor_rev()

    @property
    def resolution(self) -> float:
        return 1.0 / self.steps_per_unit

    @property
    def settings_index(self) -> int:
        """0, 1, 2 for X, Y, Z: GRBL's $100+i steps/unit, $110+i max rate, $120+i accel."""
        return GRBL_AXES.index(self.grbl_axis)

    def describe(self) -> str:
        return f"{self.grbl_axis} = {self.tool} {self.dof}"

    def force_limit(self) -> Optional[float]:
        """Thrust (N, insertion) or torque (N·m, rotation) the drive gives; None if unknown."""
        if self.limit is None:
            return None
        torque = self.limit.holding_torque_Nm * self.limit.usable_fraction * \
            self.limit.drive_efficiency
        if self.dof == INSERTION:
            return 2 * math.pi * torque / (self.drive.lead_mm * 1e-3)
        return torque * self.drive.tool_gear_teeth / self.drive.motor_gear_teeth


@dataclasses.dataclass
class Controller:
    """One GRBL board; `axes` in the order X, Y, Z they use."""
    name: str = ""
    axes: list[Axis] = dataclasses.field(default_factory=list)
    grbl_settings_file: str = ""  # relative to the robot YAML
    max_step_rate_hz: float = 30000.0  # GRBL's step ceiling on a 16 MHz Uno


@dataclasses.dataclass
class Robot:
    name: str = ""
    description: str = ""
    controllers: list[Controller] = dataclasses.field(default_factory=list)
    source: str = ""
    path: str = ""  # filled by load_robot

    def axes(self) -> list[tuple[Controller, Axis]]:
        return [(c, a) for c in self.controllers for a in c.axes]

    def dofs(self) -> list[tuple[str, str]]:
        """(tool, insertion | rotation) of every axis, board by board."""
        return [(a.tool, a.dof) for _, a in self.axes()]

    def tools(self) -> list[str]:
        return list(dict.fromkeys(tool for tool, _ in self.dofs()))

    def drives(self, tool: str, dof: str) -> bool:
        return (tool, dof) in self.dofs()

    def insertion_axis(self, tool: str) -> Optional[tuple[Controller, Axis]]:
        return next(((c, a) for c, a in self.axes() if a.tool == tool and a.dof == INSERTION),
                    None)

    def regrip(self, tool: str) -> Optional[Regrip]:
        """The clutch of `tool`'s insertion axis, or None."""
        found = self.insertion_axis(tool)
        return found[1].regrip if found else None

    def force_limits(self) -> dict:
        """{(tool, insertion | rotation): N or N·m, or None where the YAML gives no limit}."""
        return {(a.tool, a.dof): a.force_limit() for _, a in self.axes()}

    def settings_path(self, controller: Controller) -> Path:
        return Path(self.path).parent / controller.grbl_settings_file

    def sha256(self) -> str:
        return hashlib.sha256(Path(self.path).read_bytes()).hexdigest()

    def record(self) -> dict:
        """What a plan file records of the robot it was planned for."""
        return {"name": self.name, "file": self.path, "sha256": self.sha256(),
                "dofs": [list(d) for d in self.dofs()]}


def resolve_robot_path(path=DEFAULT_ROBOT) -> Path:
    """`path` as given, else the file of that name in the repository's `hardware/`."""
    path = Path(path)
    if path.is_file():
        return path
    fallback = HARDWARE_DIR / path.name
    return fallback if fallback.is_file() else path


def load_robot(path=DEFAULT_ROBOT) -> Robot:
    path = resolve_robot_path(path)
    robot = load_typed(Robot, path, what="robot")
    robot.path = str(path)
    check_robot(robot, str(path))
    return robot


def check_robot(robot: Robot, where: str):
    if not robot.controllers:
        raise ConfigError(f"{where}: 'controllers' is empty; a robot has at least one GRBL "
                          "board.")
    names = [c.name for c in robot.controllers]
    if len(set(names)) != len(names) or "" in names:
        raise ConfigError(f"{where}: controller names {names} must be given and distinct "
                          "(they name the boards' ports: --port NAME=PORT).")
    seen = {}
    for c in robot.controllers:
        here = f"{where}: controller '{c.name}'"
        if not c.axes:
            raise ConfigError(f"{here} has no axes.")
        if not c.grbl_settings_file:
            raise ConfigError(f"{here} lacks grbl_settings_file (its GRBL settings, relative "
                              "to the robot YAML).")
        letters = [a.grbl_axis for a in c.axes]
        if len(set(letters)) != len(letters) or not set(letters) <= set(GRBL_AXES):
            raise ConfigError(f"{here}: axes {letters} must be distinct GRBL axes among "
                              f"{', '.join(GRBL_AXES)}.")
        for a in c.axes:
            what = f"{here} axis {a.grbl_axis}"
            if a.dof not in DOF_KINDS:
                raise ConfigError(f"{what}: dof '{a.dof}' is not one of {', '.join(DOF_KINDS)}.")
            if not a.tool:
                raise ConfigError(f"{what}: give the tool it drives (its name in the scenario).")
            wanted = LeadScrew if a.dof == INSERTION else GearPair
            if not isinstance(a.drive, wanted):
                raise ConfigError(f"{what}: a {a.dof} axis is driven by !{wanted.__name__}, "
                                  f"not {a.drive!r}.")
            if (a.tool, a.dof) in seen:
                raise ConfigError(f"{what} drives {a.tool} {a.dof}, which "
                                  f"{seen[(a.tool, a.dof)]} already drives.")
            seen[(a.tool, a.dof)] = what
            check_positive(what, travel=a.travel, feed_per_min=a.feed_per_min,
                           max_feed_per_min=a.max_feed_per_min,
                           acceleration_per_s2=a.acceleration_per_s2, max_step=a.max_step,
                           units_per_motor_rev=a.drive.units_per_motor_rev(),
                           microstepping=a.microstepping,
                           motor_full_steps_per_rev=a.motor_full_steps_per_rev)
            if a.limit is not None:
                check_positive(f"{what} limit", holding_torque_Nm=a.limit.holding_torque_Nm,
                               drive_efficiency=a.limit.drive_efficiency,
                               usable_fraction=a.limit.usable_fraction)
                if a.limit.drive_efficiency > 1 or a.limit.usable_fraction > 1:
                    raise ConfigError(f"{what} limit: drive_efficiency and usable_fraction are "
                                      "fractions in (0, 1].")
            if a.feed_per_min > a.max_feed_per_min:
                raise ConfigError(f"{what}: feed {a.feed_per_min} exceeds its max feed "
                                  f"{a.max_feed_per_min}; lower the feed.")
            if a.dof == INSERTION and not 0.0 <= a.position_at_start <= a.travel:
                raise ConfigError(f"{what}: position_at_start={a.position_at_start} is outside "
                                  f"the stage travel 0..{a.travel} mm.")
            if a.regrip is not None:
                check_regrip(what, a, c)
            rate = a.max_feed_per_min / 60.0 * a.steps_per_unit
            if rate > c.max_step_rate_hz:
                raise ConfigError(f"{what}: max feed {a.max_feed_per_min}/min needs {rate:.0f} "
                                  f"step/s, above the board's {c.max_step_rate_hz:.0f}; lower it.")


def _accessory_output(what: str, line: str) -> str:
    words = line.split()
    code = words[0] if words else ""
    if code == "M7":
        raise ConfigError(f"{what}: M7 (mist coolant) needs ENABLE_M7 in GRBL's config.h, "
                          "which stock GRBL 1.1h leaves off (error:20); use M8/M9 or M3/M5.")
    if code not in ACCESSORY_OUTPUTS or any(not w.startswith("S") for w in words[1:]):
        raise ConfigError(f"{what}: '{line}' is not a GRBL 1.1 accessory line; use one of "
                          f"{', '.join(ACCESSORY_OUTPUTS)} (M3/M4 with S > 0 to switch on).")
    return ACCESSORY_OUTPUTS[code]


def check_regrip(what: str, a: Axis, c: Controller):
    r = a.regrip
    where = f"{what} regrip"
    if a.dof != INSERTION:
        raise ConfigError(f"{where}: only an insertion axis re-grips; remove it.")
    check_positive(where, settle_s=r.settle_s, max_insertion_mm=r.max_insertion_mm)
    if r.max_insertion_mm <= a.travel:
        raise ConfigError(f"{where}: max_insertion_mm {r.max_insertion_mm} is not beyond the "
                          f"stage travel {a.travel} mm; without re-grips that is the limit "
                          "anyway: remove the section or raise it.")
    if r.return_feed_per_min is not None and not 0 < r.return_feed_per_min <= a.max_feed_per_min:
        raise ConfigError(f"{where}: return_feed_per_min {r.return_feed_per_min} is outside "
                          f"0..{a.max_feed_per_min} (the axis's max feed).")
    clamp = {_accessory_output(where + " clamp_on", r.clamp_on),
             _accessory_output(where + " clamp_off", r.clamp_off)}
    gripper = {_accessory_output(where + " gripper_open", r.gripper_open),
               _accessory_output(where + " gripper_close", r.gripper_close)}
    if len(clamp) != 1 or len(gripper) != 1 or clamp == gripper:
        raise ConfigError(f"{where}: the clamp and the gripper each need one output of their "
                          "own (e.g. clamp M8/M9 on the coolant pin, gripper M3 S1000/M5 on the "
                          "spindle pin).")
    for other in c.axes:
        if other is not a and other.regrip is not None:
            raise ConfigError(f"{where}: axis {other.grbl_axis} of the same board re-grips too, "
                              "but a stock GRBL 1.1h board has only two accessory outputs "
                              "(coolant, spindle): give one axis per board a regrip.")
