"""The scenario's `friction:` section: wall friction in the statics' shapes (the lagged IPC
friction solve of drake_cath.statics.friction). Absent, or μ = 0: frictionless, as before."""

import dataclasses
import math
from typing import Optional, Union

from drake_cath.core.errors import ConfigError
from drake_cath.core.units import MM
from drake_cath.core.tools import check_friction_coefficient
from drake_cath.statics.friction import SLIP_PER_SEGMENT, FrictionModel



@dataclasses.dataclass
class FrictionSettings:
    # Wall μ: auto takes each tool's coating (tool YAML `coating`), a number is every tool's.
    mu: Union[float, str] = "auto"
    slip_mm: Optional[float] = None  # null: l/100
    lagging_iterations: int = 12
    settle_mm: float = 1e-3  # the shape moves less than this between lagged iterates ...
    settle_force_rtol: float = 1e-4  # ... and the lagged normal forces change less than this


def friction_model(settings: Optional[FrictionSettings], tools, segment_length_m: float,
                   where: str) -> Optional[FrictionModel]:
    """The statics' FrictionModel of the scenario's `friction:` (None when absent)."""
    if settings is None:
        return None
    mu = settings.mu
    if isinstance(mu, str):
        if mu != "auto":
            raise ConfigError(f"{where}: friction.mu must be auto or a number in [0, 1], got "
                              f"{mu!r}.")
        bare = [t.name for t in tools if t.coating is None]
        if bare:
            raise ConfigError(f"{where}: friction.mu is auto but {', '.join(bare)} give no "
                              "coating friction; add 'coating' to the tool YAML or give "
                              "friction.mu a number.")
        mus = tuple(check_friction_coefficient(t.coating.friction_coefficient,
                                               f"{where}: {t.name}'s coating") for t in tools)
    else:
        mus = (check_friction_coefficient(mu, f"{where}: friction.mu"),) * len(tools)
    slip = (SLIP_PER_SEGMENT * segment_length_m if settings.slip_mm is None
            else settings.slip_mm * MM)
    numbers = {"slip_mm": slip / MM, "settle_mm": settings.settle_mm,
               "settle_force_rtol": settings.settle_force_rtol,
               "lagging_iterations": settings.lagging_iterations}
    bad = [k for k, v in numbers.items() if not (math.isfinite(v) and v > 0)]
    if bad:
        raise ConfigError(f"{where}: friction.{bad[0]} must be positive, got {numbers[bad[0]]}.")
    return FrictionModel(mus, slip, int(settings.lagging_iterations), settings.settle_mm * MM,
                         settings.settle_force_rtol)
