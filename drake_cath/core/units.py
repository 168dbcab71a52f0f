"""SI inside, millimetres and degrees at the edges (YAML, CLI, plan file, G-code)."""

MM = 1e-3  # metres per millimetre
