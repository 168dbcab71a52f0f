"""The plan file: the contract between planning, replay, execution and studies. JSON,
lengths in mm, angles in degrees; lists indexed by tool follow `tools`; `steps[0]` is V(0).
The schema is documented in the README.

`drake_cath.plan/1` plans to a point (the goal is reached within `tolerance_mm` of
`target_mm`); `drake_cath.plan/2` adds the branch form (`goal.form: branch`, reached in a
branch at a depth), which a /1 reader would misjudge, so it carries its own format. Both
are read.
"""

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Optional

import numpy as np

from drake_cath.core.errors import DrakeCathError
from drake_cath.core.units import MM

PLAN_FORMAT = "drake_cath.plan/1"
BRANCH_PLAN_FORMAT = "drake_cath.plan/2"
READ_FORMATS = (PLAN_FORMAT, BRANCH_PLAN_FORMAT)


@dataclasses.dataclass
class PlanStep:
    segments: list[int]
    insertion_mm: list[float]
    rotation_deg: list[float]
    tip_mm: list[float]
    energy_J: float = 0.0
    contacts: int = 0
    # On a robot: each tool's insertion stage (mm, null where no axis drives it), and the
    # re-grips before this step's move ({tool, stage_from_mm, stage_to_mm}; core.regrip).
    # Absent in older plans: the stages then follow the insertions, with no re-grip.
    stage_mm: Optional[list] = None
    regrip: Optional[list] = None


@dataclasses.dataclass
class Plan:
    segment_length_mm: float
    tools: list[dict[str, Any]]  # each at least {"name": ...}
    anatomy: dict[str, Any]  # {"mesh", "sha256", "X_WA": 4x4}
    start: dict[str, Any]  # {"point_mm", "direction", "bend_reference"}
    # {"target_mm", "tolerance_mm", "avoid": [{name, center_mm, radius_mm}]}; the branch form
    # adds "form": "branch", "branch": {branch, depth_mm}, "avoid_branches".
    goal: dict[str, Any]
    steps: list[PlanStep]
    result: dict[str, Any]  # {"reached", "tip_error_mm", "explored", "planning_s"}
    provenance: dict[str, Any]
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def goal_form(self) -> str:
        return self.goal.get("form", "point")

    @property
    def format(self) -> str:
        return BRANCH_PLAN_FORMAT if self.goal_form == "branch" else PLAN_FORMAT

    def to_dict(self) -> dict:
        d = {"format": self.format, "units": {"length": "mm", "angle": "deg"}}
        for field in dataclasses.fields(self):
            if field.name != "extra":
                d[field.name] = getattr(self, field.name)
        d["steps"] = [{k: v for k, v in dataclasses.asdict(s).items()
                       if v is not None or k not in _OPTIONAL_STEP_KEYS} for s in self.steps]
        d.update(self.extra)
        return d

    def write(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        tmp.replace(path)
        return path

    @property
    def tool_names(self) -> list[str]:
        return [t["name"] for t in self.tools]

    def controls(self) -> tuple[list[list[int]], list[list[float]]]:
        """(segments per tool, rotations per tool in rad), one entry per step: what the
        statics and the planner take."""
        return ([list(s.segments) for s in self.steps],
                [[math.radians(t) for t in s.rotation_deg] for s in self.steps])

    def configurations_m_rad(self) -> np.ndarray:
        """(steps, 2 × tools): per tool its insertion (m) then its rotation (rad), the layout
        of the diagram's `configuration_m_rad` port."""
        l_m = self.segment_length_mm * MM
        return np.array([[value for m, theta in zip(s.segments, s.rotation_deg)
                          for value in (m * l_m, math.radians(theta))] for s in self.steps],
                        float).reshape(len(self.steps), 2 * len(self.tools))

    def tips_m(self) -> np.ndarray:
        """(steps, 3) the planned tip positions in the world frame (m)."""
        return np.array([s.tip_mm for s in self.steps], float) * MM


_REQUIRED_KEYS = ("segment_length_mm", "tools", "anatomy", "start", "goal", "steps", "result")
_STEP_KEYS = ("segments", "insertion_mm", "rotation_deg", "tip_mm")
_OPTIONAL_STEP_KEYS = ("stage_mm", "regrip")


def read_plan(path) -> Plan:
    """Reads and checks a plan file; raises DrakeCathError naming what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise DrakeCathError(f"plan file not found: {path}")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DrakeCathError(f"{path} is not valid JSON ({e}); is it a drake_cath plan?") from None
    if not isinstance(d, dict) or d.get("format") not in READ_FORMATS:
        raise DrakeCathError(f"{path}: 'format' must be one of {', '.join(READ_FORMATS)}, got "
                             f"{d.get('format') if isinstance(d, dict) else type(d).__name__!r}.")
    units = d.get("units", {})
    if units.get("length") != "mm" or units.get("angle") != "deg":
        raise DrakeCathError(f"{path}: units must be mm and deg, got {units}.")
    missing = [k for k in _REQUIRED_KEYS if k not in d]
    if missing:
        raise DrakeCathError(f"{path}: missing keys {missing}.")
    num_tools = len(d["tools"])
    steps = []
    for i, s in enumerate(d["steps"]):
        absent = [k for k in _STEP_KEYS if k not in s]
        if absent:
            raise DrakeCathError(f"{path}: steps[{i}] lacks {absent}.")
        for k in ("segments", "insertion_mm", "rotation_deg"):
            if len(s[k]) != num_tools:
                raise DrakeCathError(f"{path}: steps[{i}].{k} has {len(s[k])} entries for "
                                     f"{num_tools} tools.")
        if "stage_mm" in s and len(s["stage_mm"]) != num_tools:
            raise DrakeCathError(f"{path}: steps[{i}].stage_mm has {len(s['stage_mm'])} entries "
                                 f"for {num_tools} tools.")
        steps.append(PlanStep(**{k: s[k] for k in (*_STEP_KEYS, "energy_J", "contacts",
                                                   *_OPTIONAL_STEP_KEYS) if k in s}))
    if not steps:
        raise DrakeCathError(f"{path}: the plan has no steps.")
    known = set(_REQUIRED_KEYS) | {"format", "units", "provenance"}
    return Plan(segment_length_mm=float(d["segment_length_mm"]), tools=d["tools"],
                anatomy=d["anatomy"], start=d["start"], goal=d["goal"], steps=steps,
                result=d["result"], provenance=d.get("provenance", {}),
                extra={k: v for k, v in d.items() if k not in known})
