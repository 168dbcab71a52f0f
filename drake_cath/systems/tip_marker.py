"""TipMarker: draws a point of the diagram (e.g. the estimated tip) in Meshcat as a sphere.

    .. pydrake_system::

        name: TipMarker
        input_ports:
        - tip_W_m

Published once per `publish_period_s` at `publish_offset_s`, passing the context time, so a
running Meshcat recording keeps it. A point that is not finite (the wire not found in the
frame) hides the sphere: nothing is drawn that was not seen.
"""

import numpy as np
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class TipMarker(LeafSystem):
    def __init__(self, meshcat: Meshcat, path: str, radius_m: float, rgba: Rgba,
                 publish_period_s: float, publish_offset_s: float = 0.0):
        super().__init__()
        self._meshcat, self.path = meshcat, path
        self._tip = self.DeclareVectorInputPort("tip_W_m", 3)
        meshcat.SetObject(path, Sphere(radius_m), rgba)
        meshcat.SetProperty(path, "visible", False)
        self.DeclarePeriodicPublishEvent(publish_period_s, publish_offset_s, self._publish)

    def _publish(self, context):
        p = np.asarray(self._tip.Eval(context), float)
        seen = bool(np.all(np.isfinite(p)))
        time = context.get_time()
        if seen:
            self._meshcat.SetTransform(self.path, RigidTransform(p), time)
        self._meshcat.SetProperty(self.path, "visible", seen, time)
