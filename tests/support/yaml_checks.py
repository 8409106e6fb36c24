"""One check shared by the fuzz and untrusted-file tests: a YAML value is refused wherever YAML is read."""

from pathlib import Path

import pytest

from wvn_plugins.config import load_config
from wvn_plugins.core.errors import ConfigError, RecordingError
from wvn_plugins.data.recording import Recording


def assert_not_valid_yaml_anywhere(folder: Path, value: str, recording_yaml: str) -> None:
    """`value` in a config file, in a --set override and (as `recording_yaml`) in recording.yaml."""
    config = folder / "c.yaml"
    config.write_text(f"extends: offline\ndescription: {value}\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(config)
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config("offline", [f"description={value}"])
    recording = folder / "rec"
    recording.mkdir(exist_ok=True)
    (recording / "recording.yaml").write_text(recording_yaml)
    with pytest.raises(RecordingError, match="not valid YAML"):
        Recording(recording)
