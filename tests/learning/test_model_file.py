"""Model files and checkpoints written by wvn 0.1.0 still load; a newer format is refused naming its version."""

import json
import shutil
from pathlib import Path

import pytest
import torch

from wvn_plugins.core import checkpoint
from wvn_plugins.core.errors import CheckpointError
from wvn_plugins.learning.model_file import build_model, load_model, save_model
from wvn_plugins.report.metrics import read_metrics
from wvn_plugins.runtime.replay import Replay

V1 = Path(__file__).resolve().parents[1] / "assets" / "v1"


def test_a_version_1_model_loads_with_its_weights():
    config, model, payload = load_model(V1 / "model.pt")
    assert payload["version"] == 1 and model.dim == payload["model"]["describe"]["dim"]
    assert model.k_sigma == config.learning.k_sigma and model.hidden == config.learning.hidden
    for key, value in payload["model"]["state_dict"].items():
        assert torch.equal(model.state_dict()[key], value), key


def test_a_model_written_now_keeps_the_architecture_in_its_config_only(tmp_path):
    config, model, _ = load_model(V1 / "model.pt")
    save_model(tmp_path / "model.pt", config, model, 3, "here")
    payload = checkpoint.load(tmp_path / "model.pt", "wvn-model", versions=(2,))
    assert payload["model"].keys() == {"dim", "state_dict"} and payload["version"] == 2
    _, again, _ = load_model(tmp_path / "model.pt")
    assert again.describe() == model.describe() == build_model(model.dim, config.learning).describe()


def test_a_model_of_a_newer_format_is_refused_naming_its_version(tmp_path):
    payload = torch.load(V1 / "model.pt", weights_only=True)
    torch.save({**payload, "version": 3}, tmp_path / "model.pt")
    with pytest.raises(CheckpointError, match="has format version 3; this wvn reads versions 1 and 2"):
        load_model(tmp_path / "model.pt")


def test_a_version_1_checkpoint_resumes_to_the_end(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    recording = shutil.copytree(V1 / "recording", tmp_path / "recording")
    saved = torch.load(V1 / "checkpoint.pt", weights_only=True)
    saved["recording"] = str(recording)  # the recording's path on the machine that wrote it
    torch.save(saved, out / "checkpoint.pt")
    metrics = Replay.resume(out, progress=False).run()
    assert metrics["finished"] and metrics["frames"]["seen"] == 30 and metrics["schema_version"] == 3


def test_a_version_1_metrics_file_of_wvn_run_reads_through_the_schema(tmp_path):
    metrics = read_metrics(V1 / "metrics.json")
    old = json.loads((V1 / "metrics.json").read_text())
    assert metrics.runtime == "replay" and metrics.source == old["recording"] and metrics.tool == "wvn-plugins 0.1.0"
    assert metrics.training.steps == old["training"]["steps"] and metrics.frames.processed == old["frames"]["processed"]
    assert metrics.training.threshold_unchanged_steps == old["training"]["threshold_kept"]
    live = tmp_path / "live.json"
    live.write_text(json.dumps({"source": "ros", "finished": True}))
    with pytest.raises(CheckpointError, match="a live run's version 1; this wvn reads versions 2 and 3"):
        read_metrics(live)
