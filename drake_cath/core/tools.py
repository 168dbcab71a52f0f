"""Tool specs (guidewires, catheters) and their per-segment stiffness and rest curvature.

YAML uses mm, degrees, GPa and g/cm³; everything returned here is SI (m, rad, N, kg).
A tool's own frame has z along its axis and x toward its pre-bend (the bend reference):
a positive bend angle turns the tangent toward +x, a rotation about the tool's +y axis.
"""

import dataclasses
import math
from pathlib import Path
from typing import Optional

import numpy as np

from drake_cath.core.config import REQUIRED, check_positive, load_typed
from drake_cath.core.errors import ConfigError
from drake_cath.core.paths import TOOLS_DIR
from drake_cath.core.units import MM

GRAVITY_M_S2 = 9.81


@dataclasses.dataclass
class Material:
    youngs_modulus_GPa: float = REQUIRED
    poisson_ratio: float = 0.33
    density_g_cm3: float = REQUIRED


@dataclasses.dataclass
class TipSection:
    """A distal section, listed from the tip toward the hub; the body extends beyond the last."""
    length_mm: float = REQUIRED
    # Total rest bend over the section (the pre-bent tip: angle / length is its curvature).
    bend_angle_deg: float = 0.0
    # Measured EI of this section; None uses the body's.
    bending_stiffness_Nmm2: Optional[float] = None


@dataclasses.dataclass
class Coating:
    """The tool's outer surface: its Coulomb friction coefficient against a wet vessel wall
    (and, for an inner tool, against the lumen of the tool around it), with its source."""
    name: str = ""
    friction_coefficient: float = REQUIRED
    source: str = ""


@dataclasses.dataclass
class ToolSpec:
    name: str = ""
    kind: str = "guidewire"  # guidewire | catheter
    outer_diameter_mm: float = REQUIRED
    inner_diameter_mm: float = 0.0  # a catheter's lumen; 0 for a solid wire
    # Diameter of the load-bearing core, where it is smaller than the jacket (e.g. a coated
    # nitinol core); None means the whole cross-section between the diameters.
    core_diameter_mm: Optional[float] = None
    length_mm: float = REQUIRED
    travel_mm: float = REQUIRED  # how far the robot can insert it
    material: Material = dataclasses.field(default_factory=Material)
    # Measured bending stiffness; None computes E·I from the material and diameters.
    bending_stiffness_Nmm2: Optional[float] = None
    # Torsional stiffness; None uses G·J = E·I / (1 + ν) (J = 2I, G = E / 2(1 + ν)).
    torsional_stiffness_Nmm2: Optional[float] = None
    tip_sections: list[TipSection] = dataclasses.field(default_factory=list)
    # Friction of the outer surface; None: unknown (forces with friction then need a μ).
    coating: Optional[Coating] = None
    source: str = ""  # where the numbers come from

    @property
    def radius_m(self) -> float:
        return 0.5 * self.outer_diameter_mm * MM

    def second_moment_m4(self) -> float:
        outer = (self.core_diameter_mm or self.outer_diameter_mm) * MM
        inner = self.inner_diameter_mm * MM
        return math.pi * (outer**4 - inner**4) / 64.0

    def body_bending_stiffness(self) -> float:
        """EI of the tool body, N·m²."""
        if self.bending_stiffness_Nmm2 is not None:
            return self.bending_stiffness_Nmm2 * MM**2
        return self.material.youngs_modulus_GPa * 1e9 * self.second_moment_m4()

    def torsion_ratio(self) -> float:
        """GJ / EI: 1/(1+ν) for an isotropic tube, or from the measured values."""
        if self.torsional_stiffness_Nmm2 is not None:
            return self.torsional_stiffness_Nmm2 * MM**2 / self.body_bending_stiffness()
        return 1.0 / (1.0 + self.material.poisson_ratio)

    def mass_per_length(self) -> float:
        """kg/m of the whole cross-section (jacket included)."""
        outer, inner = self.outer_diameter_mm * MM, self.inner_diameter_mm * MM
        area = math.pi * (outer**2 - inner**2) / 4.0
        return self.material.density_g_cm3 * 1e3 * area

    def max_segments(self, segment_length_m: float) -> int:
        return int(math.floor(self.travel_mm * MM / segment_length_m + 1e-9))


def check_friction_coefficient(mu: float, where: str) -> float:
    """A Coulomb friction coefficient in [0, 1] (wet hydrophilic coatings: 0.01-0.1)."""
    mu = float(mu)
    if not (0.0 <= mu <= 1.0) or math.isnan(mu):
        raise ConfigError(f"{where}: friction coefficient {mu:g} is outside [0, 1]; wet "
                          "hydrophilic coatings measure 0.01-0.1, give one in that range.")
    return mu


def _section_edges_m(spec: ToolSpec) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum([s.length_mm * MM for s in spec.tip_sections])])


def segment_properties(spec: ToolSpec, num_segments: int, segment_length_m: float):
    """Per-segment stiffness diagonal and rest bending vector of a tool with `num_segments`
    inserted, segment 0 at the introducer and segment num_segments-1 at the tip.

    Returns (K_diag (M,3) in N·m, gamma_rest (M,3) in rad, in the tool's own frame). A segment
    that straddles a section boundary takes the bend inside it exactly and its length-weighted
    compliance.
    """
    M, l = num_segments, segment_length_m
    # Distance from the tip of each segment's proximal and distal ends.
    s_far = (M - np.arange(M)) * l
    s_near = s_far - l
    edges = _section_edges_m(spec)
    EI_body = spec.body_bending_stiffness()
    bend = np.zeros(M)
    compliance = np.zeros(M)
    covered = np.zeros(M)
    for k, section in enumerate(spec.tip_sections):
        overlap = np.clip(np.minimum(s_far, edges[k + 1]) - np.maximum(s_near, edges[k]), 0.0, None)
        bend += math.radians(section.bend_angle_deg) * overlap / (section.length_mm * MM)
        EI = (section.bending_stiffness_Nmm2 * MM**2 if section.bending_stiffness_Nmm2 is not None
              else EI_body)
        compliance += overlap / EI
        covered += overlap
    compliance += (l - covered) / EI_body
    EI_segment = l / compliance
    K = np.stack([EI_segment, EI_segment, EI_segment * spec.torsion_ratio()], axis=1) / l
    gamma_rest = np.zeros((M, 3))
    gamma_rest[:, 1] = bend
    return K, gamma_rest


def validate_tool(spec: ToolSpec, where: str) -> ToolSpec:
    check_positive(where, outer_diameter_mm=spec.outer_diameter_mm, length_mm=spec.length_mm,
                   travel_mm=spec.travel_mm,
                   **{"material.density_g_cm3": spec.material.density_g_cm3})
    if spec.bending_stiffness_Nmm2 is None:
        check_positive(where, **{"material.youngs_modulus_GPa": spec.material.youngs_modulus_GPa})
    if not 0.1 <= spec.outer_diameter_mm <= 12.0:
        hint = ("it looks like metres or inches" if spec.outer_diameter_mm < 0.1
                else "it looks like micrometres or French size")
        raise ConfigError(f"{where}: 'outer_diameter_mm' = {spec.outer_diameter_mm} is not a "
                          f"plausible endovascular tool diameter (0.1-12 mm); {hint}. "
                          "Give the diameter in millimetres (0.035 in = 0.889 mm).")
    if not 0.0 <= spec.inner_diameter_mm < spec.outer_diameter_mm:
        raise ConfigError(f"{where}: 'inner_diameter_mm' must be in [0, outer_diameter_mm).")
    if spec.length_mm < 10.0:
        raise ConfigError(f"{where}: 'length_mm' = {spec.length_mm} is shorter than 10 mm; "
                          "give the tool length in millimetres (260 cm = 2600 mm).")
    if spec.travel_mm > spec.length_mm:
        raise ConfigError(f"{where}: 'travel_mm' ({spec.travel_mm}) exceeds 'length_mm' "
                          f"({spec.length_mm}).")
    if not 0.0 <= spec.material.poisson_ratio < 0.5:
        raise ConfigError(f"{where}: 'material.poisson_ratio' must be in [0, 0.5).")
    for i, section in enumerate(spec.tip_sections):
        check_positive(where, **{f"tip_sections[{i}].length_mm": section.length_mm})
    if spec.coating is not None:
        check_friction_coefficient(spec.coating.friction_coefficient,
                                   f"{where}: 'coating.friction_coefficient'")
    if spec.kind not in ("guidewire", "catheter"):
        raise ConfigError(f"{where}: 'kind' must be 'guidewire' or 'catheter', got '{spec.kind}'.")
    return spec


@dataclasses.dataclass
class ToolShelf:
    """A shelf of tools to choose from (models/tools/shelves/*.yaml): every wire with every
    catheter is a pair to try, the wire innermost. Names resolve as in load_tool, or as paths
    relative to the shelf file."""
    name: str = ""
    wires: list[str] = dataclasses.field(default_factory=list)
    catheters: list[str] = dataclasses.field(default_factory=list)
    description: str = ""
    path: str = ""  # set by load_shelf

    def tool_path(self, name: str) -> Path:
        relative = Path(self.path).parent / name
        return relative.resolve() if relative.suffix and relative.is_file() else Path(name)

    def pairs(self) -> list[tuple[str, str]]:
        """(wire, catheter) as tool names or absolute paths, in the shelf's order: each wire
        with every catheter."""
        return [(str(self.tool_path(w)), str(self.tool_path(c)))
                for w in self.wires for c in self.catheters]


SHELVES_DIR = TOOLS_DIR / "shelves"


def resolve_shelf_path(name) -> Path:
    """A shelf YAML path, or a bare name in models/tools/shelves/ (e.g. 'default')."""
    path = Path(name)
    return SHELVES_DIR / f"{path}.yaml" if not path.suffix and not path.exists() else path


def load_shelf(name) -> ToolShelf:
    path = resolve_shelf_path(name)
    shelf = load_typed(ToolShelf, path, what="tool shelf")
    shelf.path = str(path.resolve())
    shelf.name = shelf.name or path.stem
    if not shelf.wires or not shelf.catheters:
        raise ConfigError(f"{path}: a shelf needs at least one wire ('wires') and one catheter "
                          f"('catheters'), by tool name or path.")
    for names, kind, key in ((shelf.wires, "guidewire", "wires"),
                             (shelf.catheters, "catheter", "catheters")):
        for name in names:
            spec = load_tool(shelf.tool_path(name))
            if spec.kind != kind:
                raise ConfigError(f"{path}: '{spec.name}' is a {spec.kind}, listed among the "
                                  f"'{key}'; move it.")
    return shelf


def load_tool(path) -> ToolSpec:
    """Loads a tool YAML; a bare name resolves to models/tools/<name>.yaml."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = TOOLS_DIR / f"{path}.yaml"
    spec = load_typed(ToolSpec, path, what="tool")
    if not spec.name:
        spec.name = path.stem
    return validate_tool(spec, str(path))
