"""Play a plan through the Drake diagram and save the Meshcat recording as a self-contained
replay.html (three.js and the animation inlined: it opens offline from a file URL).

A Simulator run plays the plan: step k is held on [k·T, (k+1)·T). The StaticsSystem solves
each step warm-started from the previous shape, the ToolVisualizer moves the tools, and
Meshcat records every transform with its time. The browser interpolates between the recorded
frames, so the wire moves smoothly from one quasi-static shape to the next.

The scene: the anatomy semi-transparent (so the tools inside show), the target as a green
sphere of the goal tolerance, each avoid region as an amber sphere, the planned tip path as a
line, and a camera in the left anterior oblique view (LAO 30°, the view that opens the arch
in angiography) framing the start, the target and the path.
"""

import dataclasses
import math
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from drake_cath.core.plan_file import Plan
from drake_cath.core.units import MM
from drake_cath.statics.telescoping import StaticsResult, TelescopingStatics
from drake_cath.systems.diagram import (DEFAULT_STEP_DURATION_S, CatheterDiagram, build_diagram,
                                        make_meshcat)
from drake_cath.viz.views import anatomy_views

LAO_DEG = 30.0
# A replay must land on the plan's recorded tips (the plan is a sequence of warm-started solves).
TIP_AGREEMENT_MM = 0.1
# Three.js's default perspective camera in Meshcat: vertical field of view.
CAMERA_FOV_DEG = 75.0
CAMERA_ASPECT = 4.0 / 3.0
TARGET_RGBA = Rgba(0.10, 0.75, 0.25, 0.55)
AVOID_RGBA = Rgba(1.00, 0.60, 0.00, 0.35)
PATH_RGBA = Rgba(0.05, 0.05, 0.05, 1.0)


@dataclasses.dataclass
class PlanPlayback:
    """A finished Simulator run of a plan. It keeps the diagram, simulator and context alive
    together (a Context outliving its Diagram crashes Python)."""
    station: CatheterDiagram
    simulator: Simulator
    shapes: list[StaticsResult]  # the statics' shape at each plan step

    @property
    def tips_W_m(self) -> np.ndarray:
        return np.array([shape.p_tip_W for shape in self.shapes])

    def tip_deviation_mm(self, plan: Plan) -> np.ndarray:
        """Per step: distance between the replayed tip and the plan's recorded tip."""
        recorded = np.array([step.tip_mm for step in plan.steps], float)
        return np.linalg.norm(self.tips_W_m / MM - recorded, axis=1)


def play_plan(plan: Plan, anatomy, statics: TelescopingStatics, *,
              meshcat: Optional[Meshcat] = None, record: bool = False,
              step_duration_s: float = DEFAULT_STEP_DURATION_S) -> PlanPlayback:
    """Simulates the whole plan, reading the shape in the middle of every step."""
    station = build_diagram(plan, statics, anatomy, step_duration_s=step_duration_s,
                            meshcat=meshcat)
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    if record and meshcat is not None:
        # Frames at the publish rate of the anatomy's visualizer; the ToolVisualizer's publish
        # times (multiples of the step duration) fall on those frames.
        station.meshcat_visualizer.StartRecording(set_transforms_while_recording=True)
    simulator.Initialize()
    shapes = []
    for k in range(len(plan.steps)):
        simulator.AdvanceTo((k + 0.5) * step_duration_s)
        shapes.append(station.shape(context))
    simulator.AdvanceTo(len(plan.steps) * step_duration_s)
    if record and meshcat is not None:
        station.meshcat_visualizer.StopRecording()
        station.meshcat_visualizer.PublishRecording()
    return PlanPlayback(station, simulator, shapes)


def add_goal_markers(meshcat: Meshcat, plan: Plan, prefix: str = "goal"):
    goal = plan.goal
    meshcat.SetObject(f"{prefix}/target", Sphere(goal["tolerance_mm"] * MM), TARGET_RGBA)
    meshcat.SetTransform(f"{prefix}/target", RigidTransform(np.asarray(goal["target_mm"]) * MM))
    for region in goal.get("avoid", []):
        path = f"{prefix}/avoid_{region['name']}"
        meshcat.SetObject(path, Sphere(region["radius_mm"] * MM), AVOID_RGBA)
        meshcat.SetTransform(path, RigidTransform(np.asarray(region["center_mm"]) * MM))
    tips = np.array([step.tip_mm for step in plan.steps], float).T * MM
    if tips.shape[1] >= 2:
        meshcat.SetLine(f"{prefix}/planned_tip_path", tips, line_width=2.0, rgba=PATH_RGBA)


def region_of_interest_W_m(plan: Plan) -> np.ndarray:
    """(2, 3) box around the start, the target, the avoid regions and the planned tips (m)."""
    points = [plan.start["point_mm"], plan.goal["target_mm"]]
    points += [step.tip_mm for step in plan.steps]
    for region in plan.goal.get("avoid", []):
        c, r = np.asarray(region["center_mm"]), region["radius_mm"]
        points += [c - r, c + r]
    points = np.array(points, float) * MM
    return np.array([points.min(axis=0), points.max(axis=0)])


def set_oblique_camera(meshcat: Meshcat, plan: Plan, anatomy, lao_deg: float = LAO_DEG,
                       margin: float = 1.25):
    """Frames the region of interest in the front view (drake_cath.viz.views), turned by
    `lao_deg` toward the patient's left when the anatomy's frame is anatomical (LAO).

    Meshcat's camera keeps world +z up, so when the anatomy's "up" is another direction the
    whole scene (/drake) is turned by R_DW, which takes the front view's right, toward-viewer
    and up axes to +x, -y and +z of the display frame D."""
    front = anatomy_views(anatomy, np.asarray(plan.start["point_mm"]) * MM,
                          np.asarray(plan.goal["target_mm"]) * MM)[0]
    R_WA = anatomy.X_WAp.rotation().matrix()
    R_DW = np.vstack([R_WA @ front.right_A, -(R_WA @ front.toward_viewer_A), R_WA @ front.up_A])
    meshcat.SetTransform("/drake", RigidTransform(RotationMatrix(R_DW), np.zeros(3)))
    box_W = region_of_interest_W_m(plan)
    corners_W = np.array([[box_W[i, 0], box_W[j, 1], box_W[k, 2]]
                          for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corners_D = corners_W @ R_DW.T
    center = corners_D.mean(axis=0)
    a = math.radians(lao_deg) if front.anatomical else 0.0
    toward_camera = np.array([math.sin(a), -math.cos(a), 0.0])
    right = np.array([math.cos(a), math.sin(a), 0.0])
    offsets = corners_D - center
    half_height = np.max(np.abs(offsets[:, 2]))
    half_width = np.max(np.abs(offsets @ right))
    depth = np.max(np.abs(offsets @ toward_camera))
    tan_half = math.tan(math.radians(0.5 * CAMERA_FOV_DEG))
    distance = margin * max(half_height / tan_half, half_width / (tan_half * CAMERA_ASPECT))
    meshcat.SetCameraPose(center + (distance + depth) * toward_camera, center)


def style_scene(meshcat: Meshcat):
    """A plain white background without grid and axes: the vessels and tools stand out."""
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetProperty("/Background", "top_color", [1.0, 1.0, 1.0])
    meshcat.SetProperty("/Background", "bottom_color", [1.0, 1.0, 1.0])


def write_replay(plan: Plan, anatomy, statics: TelescopingStatics, path, *,
                 step_duration_s: float = DEFAULT_STEP_DURATION_S,
                 meshcat: Optional[Meshcat] = None) -> Path:
    """Plays `plan` through the diagram and writes the recording as a self-contained HTML."""
    path = Path(path)
    meshcat = meshcat if meshcat is not None else make_meshcat()
    meshcat.Delete()
    meshcat.DeleteRecording()
    style_scene(meshcat)
    add_goal_markers(meshcat, plan)
    set_oblique_camera(meshcat, plan, anatomy)
    playback = play_plan(plan, anatomy, statics, meshcat=meshcat, record=True,
                         step_duration_s=step_duration_s)
    deviation = playback.tip_deviation_mm(plan)
    if deviation.max() > TIP_AGREEMENT_MM:
        k = int(np.argmax(deviation))
        warnings.warn(f"the replay's tip differs from the plan's recorded tip by "
                      f"{deviation[k]:.3f} mm at step {k + 1} (> {TIP_AGREEMENT_MM} mm): the "
                      "statics replaying the plan is not the one that planned it (tools, anatomy, "
                      "solver or segment length differ).", stacklevel=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path
