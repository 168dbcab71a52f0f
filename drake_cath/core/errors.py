"""User-facing errors: each names the problem and the fix, and the CLI prints it as one line."""


class DrakeCathError(Exception):
    """An error caused by the user's input or environment, not by a bug."""


class ConfigError(DrakeCathError):
    """A YAML file that does not describe a valid tool, anatomy, scenario or mechanism."""


class AnatomyError(DrakeCathError):
    """A mesh or landmark that cannot be used as a vessel lumen."""


class PlanningError(DrakeCathError):
    """A planning request that cannot be met."""


class ActuationError(DrakeCathError):
    """A refusal or fault while driving the robot."""


class DrakeCathWarning(UserWarning):
    """Something the user should know that does not stop the command (e.g. a repaired mesh);
    `drake-cath` prints it as one line."""
