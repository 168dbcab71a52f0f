"""The quasi-static sub-steps of a move between two configurations: the statics solves
through them (statics.telescoping.TelescopingStatics.move) and the robot executes them
(actuation.gcode), so the executed path is the modelled one."""

import numpy as np

MAX_SUBSTEP_ROTATION_RAD = np.radians(10.0)


def quasi_static_substeps(segments_from, rotations_from_rad, segments_to, rotations_to_rad
                          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(segments, rotations in rad) of each sub-step, the target last: at most one segment and
    MAX_SUBSTEP_ROTATION_RAD per tool apart, segments rounded to whole numbers on the way."""
    m0, t0 = np.asarray(segments_from), np.asarray(rotations_from_rad, float)
    m1, t1 = np.asarray(segments_to), np.asarray(rotations_to_rad, float)
    n = max(1, int(np.max(np.abs(m1 - m0))),
            int(np.ceil(np.max(np.abs(t1 - t0)) / MAX_SUBSTEP_ROTATION_RAD - 1e-9)))
    out = []
    for k in range(1, n + 1):
        m_k = m1 if k == n else np.rint(m0 + (m1 - m0) * k / n).astype(int)
        t_k = t1 if k == n else t0 + (t1 - t0) * k / n
        out.append((m_k, t_k))
    return out
