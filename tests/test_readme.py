"""The README says only what is true: its plugin examples install and run as written,
its commands exist, and its preset table matches presets.yaml."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.distributions import make_distribution
from wvn_plugins.config import load_config
from wvn_plugins.data.sim import simulate
from tests.support.cli import WVN

README = Path(__file__).parents[1] / "README.md"


def blocks(language: str) -> list[str]:
    """The README's fenced code blocks in one language, in order."""
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.S)


def plugin_examples() -> tuple[str, str, str]:
    """(entry-point module, the subsampler plugin's source, the logger's source) as the README shows them."""
    toml = next(b for b in blocks("toml") if "[project.entry-points.wvn_plugins]" in b)
    module = re.search(r'^\w+ = "(\w+)"$', toml, flags=re.M).group(1)
    python = blocks("python")
    subsampler = next(b for b in python if f"# {module}/__init__.py" in b)
    logger = next(b for b in python if "def on_training_step" in b)
    return module, subsampler, logger


@pytest.fixture(scope="module")
def readme_site(tmp_path_factory) -> Path:
    """The README's two plugin examples, each its own distribution, installed into a site folder."""
    module, subsampler, logger = plugin_examples()
    root = tmp_path_factory.mktemp("readme")
    projects = [make_distribution(root, "readme-subsampler", module, subsampler),
                make_distribution(root, "readme-logger", "readme_logger", logger)]
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(root / "site"), *map(str, projects)], check=True, capture_output=True)
    return root / "site"


@pytest.mark.slow
def test_readme_plugin_examples_install_and_run_a_replay(readme_site, tmp_path):
    recording = simulate(tmp_path / "rec", seed=2, duration=10.0, heldout=0)
    usage = re.search(r"`(subsampler: \{name: \w+, params: \{.*?\}\})` selects it", README.read_text()).group(1)
    config = tmp_path / "grid.yaml"
    config.write_text(f"extends: offline\n{usage}\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("WVN_")}
    env.update(PYTHONPATH=str(readme_site), WVN_LOAD_PLUGINS="readme-subsampler,readme-logger")
    done = subprocess.run([WVN, "run", str(config), "--recording", str(recording), "--out", str(tmp_path / "out"),
                           "--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    steps = re.findall(r"^step (\d+) at ([\d.]+) s: loss ([\d.]+)$", done.stdout, flags=re.M)
    assert len(steps) > 10 and [int(s) for s, _, _ in steps] == list(range(1, len(steps) + 1))
    cells = int(re.search(r"cells: (\d+)", usage).group(1))
    metrics = json.loads((tmp_path / "out/metrics.json").read_text())
    assert metrics["training"]["steps"] == len(steps)
    assert metrics["config"]["subsampler"] == {"name": "grid", "params": {"cells": cells}}


@pytest.mark.parametrize("command", sorted({line.split()[1] for block in blocks("sh")
                                            for line in block.splitlines() if line.startswith("wvn ")}))
def test_every_command_the_readme_shows_exists(command):
    done = subprocess.run([WVN, command, "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "usage: wvn" in done.stdout, done.stderr


def test_readme_preset_table_matches_the_presets():
    rows = re.findall(r"^\| `([\w-]+)` \| (\w+)[^|]*\| (\w+)[^|]*\| (\w+) \|", README.read_text(), flags=re.M)
    assert {name for name, *_ in rows} >= {"offline", "paper-stego", "paper-slic", "dino-random"}
    for name, backbone, subsampler, inference in rows:
        config = load_config(name)
        assert (config.backbone.name, config.subsampler.name, config.inference.name) == \
            (backbone, subsampler, inference), name
