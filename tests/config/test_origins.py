"""Where each preset value comes from (origins.yaml, `wvn config show --origin`), and the release preset pinned to its sources."""

import re
import subprocess
from importlib import resources
from pathlib import Path

import pytest
import yaml

from wvn_plugins.config import load_config, presets, value_origins
from wvn_plugins.core.errors import ConfigError
from tests.support.cli import WVN

TABLE = yaml.safe_load(resources.files("wvn_plugins").joinpath("origins.yaml").read_text())

# The release preset's values that are not the release's own, each with the reason its origin gives.
NOT_THE_RELEASES = {
    "backbone.params.weights",  # the release's fine-tuned STEGO checkpoint is on no hub
    "score.params.reference_period", "supervision.n_sup",  # unused in the release's modes
    "inference.params.method",  # how pixel inference is computed, not what
    "learning.target_fpr", "learning.threshold_window", "learning.threshold_tau", "learning.threshold_rule",
    # the deployed release computes no threshold
    "learning.memory_size", "learning.memory_gap", "learning.memory_keep",
    "learning.memory_replay", "learning.novelty_centre",  # novelty 'nearest' only
    "runtime.threads", "runtime.checkpoint_period", "runtime.on_plugin_error", "runtime.overlays", "runtime.eval_period",
    "runtime.backbone_batch",
}
NAVIGATION = ("mapper.", "planner.", "follower.", "navigation.")  # the release hands navigation to other packages


def flat(data, prefix=""):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from flat(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.parametrize("name", list(presets()))
def test_every_value_of_every_preset_names_where_it_comes_from(name):
    config = load_config(name)
    origins = value_origins(name, config)
    assert set(origins) == {key for key, _ in flat(config.model_dump())}
    for key, source in origins.items():
        assert source.split(":")[0].split(" ")[0] in ("paper", "release", "project"), f"{name} {key}: {source}"


def test_the_release_preset_is_pinned_value_by_value_to_the_release():
    config = dict(flat(load_config("release").model_dump()))
    pinned = TABLE["presets"]["release"]
    assert set(pinned) == set(config), "every value of the release preset needs its [value, source] in origins.yaml"
    for key, value in config.items():
        if key == "description":
            continue
        expected, source = pinned[key]
        assert value == expected, f"release preset {key} = {value!r}, but origins.yaml pins {expected!r} ({source})"
        if key in NOT_THE_RELEASES or key.startswith(NAVIGATION):
            assert not source.startswith("release"), f"{key}: {source}"
        else:
            assert source.startswith("release: ") and (".py" in source or ".yaml" in source), f"{key}: {source}"


def test_the_release_preset_differs_from_the_paper_presets_where_the_release_does():
    paper, release = load_config("paper-stego"), load_config("release")
    assert (release.learning.confidence, release.learning.k_sigma, release.learning.reduction) == ("linear", 1.0, "mean")
    assert (paper.learning.confidence, paper.learning.k_sigma, paper.learning.reduction) == ("gaussian", 2.0, "sum")
    assert (release.runtime.weight_sync_period, paper.runtime.weight_sync_period) == (1.0, 5.0)
    assert release.score.params["rate"] == 10.0 and paper.score.params["rate"] is None
    assert paper.subsampler.params == release.subsampler.params and paper.image_resize == release.image_resize == "crop"


def test_config_show_origin_prints_each_value_with_its_source():
    done = subprocess.run([WVN, "config", "show", "--origin", "release", "--set", "learning.lr=0.01"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = {line.split(" = ")[0]: line for line in done.stdout.splitlines()}
    assert "default.yaml supervision_callback_rate" in lines["score.params.rate"]
    assert lines["score.params.rate"].startswith("score.params.rate = 10.0 ")
    assert lines["learning.lr"].endswith("--set learning.lr=0.01") and "= 0.01 " in lines["learning.lr"]
    assert "project: 12 m, benchmarks/quality.py" in value_origins("offline")["mission.reprojection_range"]


def test_origins_are_those_of_presets_only(tmp_path):
    with pytest.raises(ConfigError, match="'my.yaml' is not a preset; the origins are those of presets: offline"):
        value_origins("my.yaml")
    path = tmp_path / "my.yaml"
    path.write_text("extends: release\n")
    done = subprocess.run([WVN, "config", "show", "--origin", str(path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "is not a preset" in done.stderr


def parity_settings() -> list[str]:
    """Each `key: value, ...` setting in the last column of docs/parity.md's tables."""
    text = (Path(__file__).parents[2] / "docs" / "parity.md").read_text()
    cells = [line.rstrip(" |").rsplit("|", 1)[-1] for line in text.splitlines()
             if line.startswith("| ") and not line.startswith("| what") and not line.startswith("| ---")]
    spans = [span for cell in cells for span in re.findall(r"`([\w.]+: [^`]+)`", cell)]
    return [span for span in spans if not span.startswith("backbone.params.weights: /path")]


def test_docs_parity_lists_settings_that_a_preset_accepts():
    settings = parity_settings()
    assert len(settings) >= 18
    for setting in settings:
        overrides = [pair.replace(": ", "=", 1) for pair in setting.split(", ")]
        accepted = []
        for name in presets():
            try:
                load_config(name, overrides)
                accepted.append(name)
            except ConfigError:
                pass
        assert accepted, f"docs/parity.md: no preset accepts {setting}"
