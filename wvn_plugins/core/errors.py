"""Errors a user can act on.

Every error the project raises on purpose derives from `WvnError`. Its message names
the file, the field and the value that are wrong and says what would be right; the CLI
prints it as one paragraph without a traceback (``wvn --debug`` shows the traceback).
"""


class WvnError(Exception):
    """An error caused by input the user controls (a config, a recording, a file)."""


class ConfigError(WvnError):
    """A YAML config or a preset is invalid."""


class PluginError(WvnError):
    """A plugin could not be loaded, built, or returned something it must not."""


class RecordingError(WvnError):
    """A recording folder (SPEC section 5) is malformed."""


class InputError(WvnError):
    """A value handed to a pipeline stage is unusable (image, pose, velocity, K)."""


class CheckpointError(WvnError):
    """A checkpoint or model file is missing, corrupt or of the wrong kind."""
