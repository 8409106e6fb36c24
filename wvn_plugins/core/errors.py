"""Errors a user can act on.

Every error the project raises on purpose derives from `WvnError`. Its message names
the file, the field and the value that are wrong and says what would be right; the CLI
prints it as one paragraph without a traceback (``wvn --debug`` shows the traceback).
"""

from __future__ import annotations

from pathlib import Path


class WvnError(Exception):
    """An error caused by input the user controls (a config, a recording, a file).

    Besides its message, for programs: `kind` (which part of the input: for a recording
    "meta", "states", "images" or "labels"), `path` (the file) and `line` (its line),
    each None where not known.
    """

    def __init__(self, message: str = "", *, kind: str | None = None, path: str | Path | None = None,
                 line: int | None = None):
        super().__init__(message)
        self.kind, self.path, self.line = kind, path, line


class ConfigError(WvnError):
    """A YAML config or a preset is invalid."""


class PluginError(WvnError):
    """A plugin could not be loaded, built, or returned something it must not."""


class RecordingError(WvnError):
    """A recording folder (docs/recordings.md) is malformed."""


class InputError(WvnError):
    """A value handed to a pipeline stage is unusable (image, pose, velocity, K)."""


class CheckpointError(WvnError):
    """A checkpoint or model file is missing, corrupt or of the wrong kind."""
