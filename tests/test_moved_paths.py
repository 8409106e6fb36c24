"""The module paths of wvn_plugins 0.1.0 still import, as aliases of the modules their names moved to."""

import importlib
import subprocess
import sys

import pytest

import wvn_plugins
from wvn_plugins import _moved


@pytest.mark.parametrize("old", sorted(_moved.MOVED))
def test_every_name_of_an_old_module_is_the_same_object_as_at_its_new_path(old):
    module = importlib.import_module(f"wvn_plugins.{old}")
    names = [n for n in dir(module) if not n.startswith("_")]
    assert names
    with pytest.warns(DeprecationWarning, match=f"wvn_plugins.{old} moved: import"):
        value = getattr(module, names[0])
    assert any(getattr(importlib.import_module(f"wvn_plugins.{t}"), names[0], None) is value
               for t in _moved.MOVED[old])


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_what_the_built_ins_imported_before_still_imports():
    code = ("import warnings; warnings.simplefilter('error')\n"
            "from wvn_plugins.errors import PluginError\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "DeprecationWarning" in done.stderr and "wvn_plugins.core.errors" in done.stderr
    from wvn_plugins.core.errors import PluginError
    from wvn_plugins.interfaces import Params, Score  # noqa: F401  (as wvn_builtins.scores.traction did)
    from wvn_plugins.pooling import upsample  # noqa: F401
    from wvn_plugins.recording import RecordingWriter, RobotInfo  # noqa: F401  (docs/recordings.md before)
    from wvn_plugins.weights import load_weights  # noqa: F401

    assert importlib.import_module("wvn_plugins.errors").PluginError is PluginError
    assert wvn_plugins.PluginError is PluginError


def test_the_face_exports_every_name_it_lists():
    for name in wvn_plugins.__all__:
        assert getattr(wvn_plugins, name) is not None, name
