"""The truth world: the plant the controller does not know exactly.

The project's statics run with truth parameters: the vessels moved by (a, b, α) as in the
study (drake_cath.study.grid), each tool's bending stiffness scaled, its pre-bend changed,
a fraction of each commanded turn lost at the hub and a dead band at the hub on each reversal
of the rotation (drake_cath.systems.hub_loss). The controller sees only images and
its own commands.
"""

import dataclasses
import math

from drake_cath.core.errors import ConfigError, DrakeCathError
from drake_cath.core.units import MM
from drake_cath.imaging.toolfit import adjusted_tools
from drake_cath.planning.scenario import build_statics
from drake_cath.planning.setup import Setup, ThroughSetup
from drake_cath.systems.hub_loss import actual_rotation_sequence
from drake_cath.study.grid import CoronalFrame, PerturbationFrame

KEYS = ("a_mm", "b_mm", "alpha_deg", "ei_scale", "bend_deg", "hub_loss", "hub_deadband_deg")


@dataclasses.dataclass
class TruthSpec:
    a_mm: float = 0.0
    b_mm: float = 0.0
    alpha_deg: float = 0.0
    ei_scale: float = 1.0  # every tool's EI times this
    bend_deg: float = 0.0  # added to every pre-bent tip section's bend angle
    hub_loss: float = 0.0  # the fraction of each commanded turn the hub loses (0..1)
    hub_deadband_deg: float = 0.0  # lost after each reversal of the rotation, at most (≥ 0)

    @classmethod
    def parse(cls, text: str) -> "TruthSpec":
        """`a_mm=5,b_mm=-7.5,alpha_deg=10,ei_scale=0.8,bend_deg=-5,hub_loss=0.1,
        hub_deadband_deg=3`."""
        values = {}
        for item in filter(None, (s.strip() for s in (text or "").split(","))):
            key, _, value = item.partition("=")
            if key not in KEYS or not value:
                raise ConfigError(f"--truth: '{item}' is not KEY=VALUE with KEY one of "
                                  f"{', '.join(KEYS)}.")
            try:
                values[key] = float(value)
            except ValueError:
                raise ConfigError(f"--truth: {key}={value} is not a number.") from None
        spec = cls(**values)
        if not spec.ei_scale > 0:
            raise ConfigError(f"--truth: ei_scale must be positive, got {spec.ei_scale}.")
        if not 0.0 <= spec.hub_loss < 1.0:
            raise ConfigError(f"--truth: hub_loss is a fraction in [0, 1), got {spec.hub_loss}.")
        if not 0.0 <= spec.hub_deadband_deg < 180.0:
            raise ConfigError(f"--truth: hub_deadband_deg is an angle in [0, 180) deg, got "
                              f"{spec.hub_deadband_deg}.")
        return spec

    @property
    def pose(self) -> tuple:
        return (self.a_mm, self.b_mm, self.alpha_deg)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def truth_tools(tools, ei_scale: float, bend_deg: float) -> list:
    """The tools as they really are: every EI scaled (body and sections), pre-bends changed."""
    return adjusted_tools(tools, [ei_scale] * len(tools), [bend_deg] * len(tools))


@dataclasses.dataclass
class TruthWorld(ThroughSetup):
    spec: TruthSpec
    setup: Setup  # the moved anatomy, with the truth tools' statics
    frame: CoronalFrame

    def actual_rotation_sequence(self, commanded_rad, initial_rad) -> list:
        """The tips' rotations over a sequence of commanded rotations (steps × tools) from
        V(0): each turn less the hub's fraction loss, and its dead band after each reversal."""
        return actual_rotation_sequence(commanded_rad, initial_rad, self.spec.hub_loss,
                                        math.radians(self.spec.hub_deadband_deg)).tolist()

    def actual_rotations(self, commanded_rad, initial_rad) -> list:
        """The tips' rotations after one turn from V(0) straight to `commanded_rad`."""
        return self.actual_rotation_sequence([initial_rad, commanded_rad], initial_rad)[-1]


def make_truth_world(nominal: Setup, spec: TruthSpec,
                     frame: PerturbationFrame | None = None) -> TruthWorld:
    """The truth world of a scenario; refuses one whose introducer is outside the moved lumen
    (the tools would start in the wall: no real patient is like that)."""
    coronal = CoronalFrame.from_spec(frame or PerturbationFrame(), nominal.anatomy.landmarks_A())
    moved = nominal.moved(coronal.X_AAp(*spec.pose))
    clearance = max(t.radius_m for t in nominal.tools)
    d = float(moved.anatomy.exact_signed_distance(moved.statics.p_WB[None])[0])
    if d < clearance:
        raise DrakeCathError(
            f"truth world a={spec.a_mm} mm, b={spec.b_mm} mm, α={spec.alpha_deg} deg puts the "
            f"introducer {d / MM:.2f} mm from the moved wall (needs {clearance / MM:.2f} mm "
            f"inside): the tools would start outside the lumen; choose a smaller perturbation.")
    tools = truth_tools(nominal.tools, spec.ei_scale, spec.bend_deg)
    statics = build_statics(nominal.scenario, moved.anatomy, tools)
    setup = Setup(nominal.scenario, moved.anatomy, tools, statics, moved.task, nominal.space)
    if not math.isfinite(d):
        raise DrakeCathError("truth world: the introducer's distance to the wall is not finite.")
    return TruthWorld(spec, setup, coronal)
