"""A model and the backbone that feeds it must agree on the feature size E: a model.pt or a checkpoint
whose network takes other features than the backbone of its config gives is refused when it is loaded,
naming both sizes, not as torch's "mat1 and mat2 shapes cannot be multiplied" on the first frame."""

import subprocess

import cv2
import numpy as np
import pytest
import torch

from tests.support import scenes
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import CheckpointError
from wvn_plugins.core.files import CHECKPOINT
from wvn_plugins.learning.model_file import build_model, save_model
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.runtime.replay import Replay, run_replay
from tests.support.cli import WVN



def backbone_dim(config) -> int:
    pipeline = build_pipeline(config)
    try:
        return pipeline.backbone.dim
    finally:
        pipeline.close()


def test_predict_with_a_model_of_another_feature_size_names_both_sizes(tmp_path):
    """What a backbone plugin that changed its dim since the model was trained (or a model.pt put together
    from another run) looks like: the saved config's backbone gives E, the network takes E + 5."""
    config = load_config("offline")
    dim = backbone_dim(config)
    save_model(tmp_path / "model.pt", config, build_model(dim + 5, config.learning), 10, "elsewhere")
    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), np.full((96, 128, 3), 90, np.uint8))
    out = tmp_path / "pred"
    result = subprocess.run([WVN, "predict", "--model", str(tmp_path / "model.pt"), "--images", str(images),
                             "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and "mat1 and mat2" not in result.stderr
    assert (f"model '{tmp_path / 'model.pt'}' takes features of size E={dim + 5}, but backbone 'multiscale' "
            "(distribution 'wvn-plugins' ") in result.stderr
    assert f"gives E={dim}" in result.stderr
    assert not out.exists()  # refused before anything was written


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A real run stopped half way: its checkpoint.pt."""
    walk = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(walk, length=3.0)
    out = tmp_path_factory.mktemp("run") / "run"
    run_replay(load_config("offline", ["runtime.overlays=0"]), walk, out, progress=False, stop_at=1.5)
    return out


def test_resume_with_a_backbone_of_another_feature_size_names_both_sizes(stopped, tmp_path):
    saved = torch.load(stopped / CHECKPOINT, weights_only=True)
    trained_dim = saved["learner"]["trainer"]["model_config"]["dim"]
    backbone = {**saved["config"]["backbone"]}
    backbone["params"] = {**backbone["params"], "scales": backbone["params"]["scales"][:1]}  # fewer channels
    config = {**saved["config"], "backbone": backbone}
    now_dim = backbone_dim(load_config(config))
    assert now_dim != trained_dim
    out = tmp_path / "run"
    out.mkdir()
    torch.save({**saved, "config": config}, out / CHECKPOINT)
    with pytest.raises(CheckpointError) as info:
        Replay.resume(out, progress=False)
    message = str(info.value)
    assert f"checkpoint '{out / CHECKPOINT}' takes features of size E={trained_dim}" in message
    assert "backbone 'multiscale' (distribution 'wvn-plugins' " in message and f"gives E={now_dim}" in message
