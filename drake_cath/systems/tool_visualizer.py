"""ToolVisualizer: draws each tool in Meshcat as a sphere per node and a cylinder per
segment."""

from typing import Sequence

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from drake_cath.core.tools import ToolSpec

# Innermost first: a dark steel-blue wire, then a light sea-green catheter, then amber.
DEFAULT_TOOL_RGBA = [(0.10, 0.20, 0.65, 1.0), (0.15, 0.70, 0.55, 1.0), (0.95, 0.65, 0.10, 1.0)]


def segment_pose(p_start, p_end) -> RigidTransform:
    """Pose of a z-axis cylinder centred between two nodes and pointing from start to end."""
    axis = np.asarray(p_end, float) - np.asarray(p_start, float)
    length = np.linalg.norm(axis)
    R = RotationMatrix.MakeFromOneVector(axis / length, 2) if length > 1e-12 else RotationMatrix()
    return RigidTransform(R, 0.5 * (np.asarray(p_start) + np.asarray(p_end)))


class ToolVisualizer(LeafSystem):
    """Draws the tools in the caller's Meshcat from the StaticsSystem's outputs.

    .. pydrake_system::

        name: ToolVisualizer
        input_ports:
        - node_positions_W_m
        - tool_segments

    Meshcat animations (and so the HTML replay) carry only transforms and properties, not new
    geometry, so every node and segment a tool can ever have is created once, at construction,
    and each publish moves them with SetTransform (passing the context time, which Meshcat
    records when a recording is running). A segment that is not inserted is parked on the
    tool's last inserted segment and a node on its tip node: same radius, same colour, hidden
    without a property change. The replay interpolates between published frames, so a newly
    inserted segment then grows out of the tip instead of flying in from elsewhere. Tools are
    drawn innermost first, each at its own radius, so an outer catheter sheathes the guidewire
    where they overlap.
    """

    def __init__(self, meshcat: Meshcat, tools: Sequence[ToolSpec], segment_length_m: float,
                 num_nodes: int, publish_period_s: float, publish_offset_s: float = 0.0,
                 prefix: str = "tools", rgba: Sequence[Sequence[float]] | None = None):
        super().__init__()
        self._meshcat = meshcat
        self._prefix = prefix
        self.num_nodes = int(num_nodes)
        self._names = [tool.name or f"tool_{j}" for j, tool in enumerate(tools)]
        self._node_positions_port = self.DeclareVectorInputPort("node_positions_W_m",
                                                                3 * self.num_nodes)
        self._segments_port = self.DeclareVectorInputPort("tool_segments", len(tools))
        self.DeclareInitializationPublishEvent(self._publish)
        self.DeclarePeriodicPublishEvent(publish_period_s, publish_offset_s, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        colours = list(rgba) if rgba is not None else DEFAULT_TOOL_RGBA
        for j, tool in enumerate(tools):
            colour = Rgba(*colours[j % len(colours)])
            for k in range(self.num_nodes):
                meshcat.SetObject(self.node_path(j, k), Sphere(tool.radius_m), colour)
            for k in range(self.num_nodes - 1):
                meshcat.SetObject(self.segment_path(j, k),
                                  Cylinder(tool.radius_m, segment_length_m), colour)

    def node_path(self, tool: int, node: int) -> str:
        return f"{self._prefix}/{self._names[tool]}/node_{node:03d}"

    def segment_path(self, tool: int, segment: int) -> str:
        return f"{self._prefix}/{self._names[tool]}/segment_{segment:03d}"

    def _publish(self, context):
        p_W = np.asarray(self._node_positions_port.Eval(context)).reshape(self.num_nodes, 3)
        segments = np.rint(self._segments_port.Eval(context)).astype(int)
        time = context.get_time()
        for j, m in enumerate(segments):
            m = int(np.clip(m, 1, self.num_nodes - 1))
            last_segment = segment_pose(p_W[m - 1], p_W[m])
            tip = RigidTransform(p_W[m])
            for k in range(self.num_nodes):
                X = RigidTransform(p_W[k]) if k <= m else tip
                self._meshcat.SetTransform(self.node_path(j, k), X, time)
            for k in range(self.num_nodes - 1):
                X = segment_pose(p_W[k], p_W[k + 1]) if k < m else last_segment
                self._meshcat.SetTransform(self.segment_path(j, k), X, time)
