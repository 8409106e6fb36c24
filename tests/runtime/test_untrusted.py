"""Files from elsewhere never run code: model.pt, checkpoint.pt, DINO/STEGO weights, configs, recordings.

Each crafted file tries to create a marker file when unpickled (os.system, posix.system,
exec, eval, open, subprocess.Popen, a function of wvn itself, a nested pickle, ...), in
the zip format torch writes, torch's legacy format and a bare pickle. Loading
must raise the project's own error, or (weights files only) bind the unknown names to
inert stand-ins and then refuse the content; the marker must never appear. Configs
choose plugins by registered name only: an import path is just an unknown name.
"""

from __future__ import annotations

import builtins
import functools
import operator
import os
import pickle
import subprocess
from pathlib import Path

import pytest
import torch
import yaml

from tests.support import scenes
from wvn_plugins.core import checkpoint
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import CheckpointError, ConfigError, PluginError, WvnError
from wvn_plugins.pipeline.build import build_plugin
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.core.files import CHECKPOINT, MODEL
from wvn_plugins.runtime.replay import Replay, run_replay
from wvn_plugins.plugin.weights import load_weights
from tests.support.yaml_checks import assert_not_valid_yaml_anywhere


class Call:
    """Unpickling this calls fn(*args): what an attacker's file does."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def attacks(marker: Path) -> dict[str, object]:
    m = str(marker)
    touch = f"open({m!r}, 'w').close()"
    return {
        "os.system": Call(os.system, f"touch {m}"),
        "posix.system": Call(__import__("posix").system, f"touch {m}"),
        "builtins.exec": Call(builtins.exec, touch),
        "builtins.eval": Call(builtins.eval, touch),
        "builtins.open": Call(builtins.open, m, "w"),
        "subprocess.Popen": Call(subprocess.Popen, ["touch", m]),
        "subprocess.check_output": Call(subprocess.check_output, ["touch", m]),
        "pathlib.Path.touch": Call(Path.touch, marker),
        "functools.partial": Call(functools.partial(os.system, f"touch {m}")),
        "operator.methodcaller": Call(operator.methodcaller("touch"), marker),
        "pickle.loads": Call(pickle.loads, pickle.dumps(Call(os.system, f"touch {m}"))),
        "wvn_plugins.core.checkpoint.write_text_atomic": Call(checkpoint.write_text_atomic, marker, "pwned"),
        "shutil.copyfile": Call(__import__("shutil").copyfile, __file__, m),
    }


FORMATS = ("zip", "legacy", "pickle")


def write(path: Path, payload, fmt: str) -> Path:
    if fmt == "zip":
        torch.save(payload, path)
    elif fmt == "legacy":
        torch.save(payload, path, _use_new_zipfile_serialization=False)
    else:
        path.write_bytes(pickle.dumps(payload, protocol=2))
    return path


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "pwned"
    yield path
    assert not path.exists(), "a file ran code on load"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A real model.pt and checkpoint.pt (run stopped half way) to tamper with."""
    walk = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(walk, length=3.0)
    out = tmp_path_factory.mktemp("run")
    run_replay(load_config("offline", ["runtime.overlays=0"]), walk, out, progress=False, stop_at=1.5)
    return walk, out


@pytest.mark.parametrize("fmt", FORMATS)
def test_model_file_with_code_is_refused(marker, tmp_path, fmt):
    for name, attack in attacks(marker).items():
        path = write(tmp_path / f"model-{fmt}.pt", {"kind": "wvn-model", "version": 1, "model": attack}, fmt)
        with pytest.raises(CheckpointError) as info:
            load_model(path)
        assert str(path) in str(info.value), name
        with pytest.raises(CheckpointError):
            checkpoint.load(path, "wvn-model")


@pytest.mark.parametrize("fmt", FORMATS)
def test_checkpoint_with_code_is_refused_on_resume(marker, trained, tmp_path, fmt):
    out = tmp_path / "out"
    out.mkdir()
    saved = torch.load(trained[1] / CHECKPOINT, weights_only=True)
    for name, attack in attacks(marker).items():
        write(out / CHECKPOINT, {**saved, "learner": {**saved["learner"], "score": attack}}, fmt)
        with pytest.raises(CheckpointError) as info:
            Replay.resume(out, progress=False)
        assert str(out / CHECKPOINT) in str(info.value), name


def test_model_and_checkpoint_saved_configs_cannot_name_code(trained, tmp_path):
    """The config inside a file is validated like any other: an import path is an unknown plugin."""
    saved = torch.load(trained[1] / MODEL, weights_only=True)
    for target in ("os:system", "wvn_plugins.cli:main", "builtins.exec"):
        config = {**saved["config"], "backbone": {"name": target, "params": {}}}
        torch.save({**saved, "config": config}, tmp_path / MODEL)
        with pytest.raises(ConfigError, match="is not available"):
            load_model(tmp_path / MODEL)
    out = tmp_path / "out"
    out.mkdir()
    state = torch.load(trained[1] / CHECKPOINT, weights_only=True)
    torch.save({**state, "config": {**state["config"], "subsampler": {"name": "os:system"}}}, out / CHECKPOINT)
    with pytest.raises(ConfigError, match="subsampler 'os:system' is not available"):
        Replay.resume(out, progress=False)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("suffix", [".pth", ".ckpt"])
def test_weights_file_with_code_never_runs_it(marker, tmp_path, fmt, suffix):
    """DINO .pth and STEGO .ckpt: refused outright (os, sys, posix, nt) or read with inert stand-ins."""
    for name, attack in attacks(marker).items():
        path = write(tmp_path / f"weights{suffix}", {"state_dict": {"w": torch.zeros(2)}, "hparams": attack}, fmt)
        try:
            loaded = load_weights(path)
        except CheckpointError as exc:
            assert str(path) in str(exc)
            continue
        hparams = loaded["hparams"]  # what stands in for the attack holds its arguments, and ran nothing
        assert type(hparams).__name__ in name or "inert" in repr(hparams), (name, hparams)


@pytest.mark.parametrize("plugin, preset", [("stego", "paper-stego"), ("dino", "paper-slic")])
def test_backbones_refuse_weights_files_with_code(marker, tmp_path, plugin, preset):
    registry = get_registry()
    for name, attack in attacks(marker).items():
        path = write(tmp_path / f"{plugin}.ckpt", {"state_dict": attack}, "zip")
        config = load_config(preset, [f"backbone.params.weights={path}"])
        with pytest.raises(WvnError) as info:
            build_plugin(registry, "backbone", config, torch.device("cpu"))
        assert isinstance(info.value, (CheckpointError, PluginError)) and str(path) in str(info.value), name


def test_safetensors_that_is_not_one(tmp_path):
    path = tmp_path / "w.safetensors"
    for data in (b"", b"\xff" * 8 + b"{}", (2**40).to_bytes(8, "little") + b"{}", pickle.dumps(Call(os.system, "true"))):
        path.write_bytes(data)
        with pytest.raises(CheckpointError, match="safetensors"):
            load_weights(path)


@pytest.mark.parametrize("slot", ["backbone", "subsampler", "score", "inference"])
@pytest.mark.parametrize("target", ["os:system", "wvn_plugins.cli:main", "builtins.exec", "subprocess.Popen",
                                    "wvn_builtins.backbones.dino:DinoBackbone", "__import__('os').system"])
def test_config_cannot_name_a_plugin_by_import_path(tmp_path, slot, target):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"extends": "offline", slot: {"name": target}}))
    with pytest.raises(ConfigError, match=f"{slot} '.*' is not available"):
        load_config(path)
    with pytest.raises(ConfigError, match="is not available"):
        load_config("offline", [f"{slot}.name={target}"])


@pytest.mark.parametrize("tag", [
    "!!python/object/apply:os.system ['touch {m}']",
    "!!python/object/new:subprocess.Popen [['touch', '{m}']]",
    "!!python/name:os.system",
    "!!python/module:os",
    "!!python/object:wvn_plugins.config.Config {{}}",
])
def test_yaml_tags_never_build_objects(marker, tmp_path, tag):
    text = tag.format(m=marker)
    assert_not_valid_yaml_anywhere(tmp_path, text, f"version: 1\nrobot: {text}\n")
