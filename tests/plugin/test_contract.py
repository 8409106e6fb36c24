"""The plugin contract's sharp edges, with real third-party distributions installed at test time: what a
score returns and what it leaves in `skipped` is checked at its boundary and reported naming the plugin and
its distribution, and the run still writes what it learned."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import scenes
from tests.support.distributions import make_distribution
from tests.support.cli import WVN


SLIP_SCORE = '''
"""A third-party score that turns bad after a while, in one of several ways."""
import json
from pathlib import Path
from typing import Literal

from wvn_plugins import Params, Score, ScoredState, hookimpl


class Slip(Score):
    """tau from the ratio of measured to commanded speed; after `after` s it misbehaves."""

    name = "slip"

    class Params(Params):
        after: float = 1e9
        fault: Literal["none", "nan", "high", "int_skipped"] = "none"
        skipped_at_start: Literal["dict", "int"] = "dict"

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.skipped = {"no_pose": 0} if self.params.skipped_at_start == "dict" else 0
        self.first = None

    def update(self, state):
        self.first = state.t if self.first is None else self.first
        late = state.t - self.first > self.params.after
        if late and self.params.fault == "int_skipped":
            self.skipped = 3
        tau = min(1.0, max(0.0, state.v[0] / max(state.cmd[0], 1e-6)))
        if late and self.params.fault == "nan":
            tau = float("nan")
        if late and self.params.fault == "high":
            tau = 1.7
        return [ScoredState(state.t, state.T_world_base, tau)]


@hookimpl
def register_scores(register):
    register(Slip)


@hookimpl
def on_run_finished(summary):
    Path(summary.out_dir, "observed.json").write_text(json.dumps({"finished": summary.metrics["finished"]}))
'''


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("contract")
    project = make_distribution(root, "wvn-slip", "wvn_slip", SLIP_SCORE, version="0.3.0")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(root / "site"), str(project)], check=True, capture_output=True, text=True)
    return root / "site"


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=4.0)
    return path


def run(site: Path, walk: Path, out: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WVN_")}
    env.update(PYTHONPATH=str(site), WVN_LOAD_PLUGINS="wvn-slip")
    sets = [arg for o in ("score.name=slip", "runtime.overlays=0", *overrides) for arg in ("--set", o)]
    return subprocess.run([WVN, "run", "offline", "--recording", str(walk), "--out", str(out), "--quiet", *sets],
                          capture_output=True, text=True, env=env, timeout=600)


SLIP = "score 'slip' (distribution 'wvn-slip' 0.3.0)"


def test_a_skipped_that_is_no_mapping_fails_at_the_start_naming_the_plugin(site, walk, tmp_path):
    result = run(site, walk, tmp_path / "out", "score.params.skipped_at_start=int")
    assert result.returncode == 2, result.stderr
    assert f"{SLIP} has skipped = 0 (int); expected a dict of cause -> count" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "out").exists()


@pytest.mark.parametrize("fault, what", [("nan", "returned tau = nan at t = "), ("high", "returned tau = 1.7 at t = "),
                                         ("int_skipped", "has skipped = 3 (int)")])
def test_a_score_going_bad_mid_run_is_a_plugin_fault_and_the_run_keeps_what_it_learned(site, walk, tmp_path, fault,
                                                                                         what):
    out = tmp_path / "out"
    result = run(site, walk, out, f"score.params.fault={fault}", "score.params.after=2.5")
    assert result.returncode == 2, result.stdout + result.stderr
    assert "stopping the run (20 states in a row failed)" in result.stderr
    assert f"{SLIP} {what}" in result.stderr and "Traceback" not in result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["skipped"]["plugin_error"] == 20 and metrics["training"]["steps"] > 0
    assert all(SLIP in message for message in metrics["skip_details"]["plugin_error"])
    assert (out / "model.pt").is_file()
    assert json.loads((out / "observed.json").read_text()) == {"finished": False}  # on_run_finished was called


# --- in process: the attributes the core reads, on plugins built the way the runtime builds them -----------


def test_what_the_core_reads_from_a_built_plugin_is_checked_naming_it():
    import numpy as np
    import torch

    from wvn_plugins import Backbone, PluginError, Subsampler
    from wvn_plugins.config import SlotConfig, load_config
    from wvn_plugins.pipeline.build import construct
    from wvn_plugins.plugin.boundary import check_state, plugin_label
    from wvn_plugins.plugin.registry import PluginInfo

    class Texty(Backbone):
        name = "texty"
        dim = "384"  # a string where the feature size goes

    class Remembers(Subsampler):
        name = "remembers"

        def state_dict(self):
            return {"seen": [1, 2], "last": np.zeros(3)}

    config = load_config("offline").model_copy(update={"backbone": SlotConfig(name="texty"),
                                                       "subsampler": SlotConfig(name="remembers")})
    texty = PluginInfo("backbone", "texty", Texty, "wvn-texty", "2.0")
    with pytest.raises(PluginError, match=r"backbone 'texty' \(distribution 'wvn-texty' 2.0\) has dim = '384'; "
                                          "expected its feature size E, an int > 0"):
        construct(texty, config, torch.device("cpu"))
    remembers = construct(PluginInfo("subsampler", "remembers", Remembers, "wvn-mem", "1.0"), config,
                          torch.device("cpu"))
    with pytest.raises(PluginError, match=r"subsampler 'remembers' \(distribution 'wvn-mem' 1.0\): state_dict\(\) "
                                          r"holds a ndarray at 'last'; expected plain data"):
        check_state(plugin_label("subsampler", remembers), remembers.state_dict())
