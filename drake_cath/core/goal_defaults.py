"""The branch goal's defaults, shared by the anatomy intake (the targets it writes) and the
planner (`--target`): the tip this deep into the target branch, deep enough for a catheter to
track over the wire, and avoid regions entered when a tool is this deep into a sibling."""

DEFAULT_DEPTH_MM = 20.0
DEFAULT_BEYOND_MM = 3.0
