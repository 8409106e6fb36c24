"""The plugin system, end to end: real third-party distributions built and installed at
test time into a temporary site folder, seen by the real `wvn` console script."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wvn_plugins.core.errors import PluginError
from wvn_plugins.plugin.interfaces import Subsampler
from tests.support.distributions import make_distribution
from tests.support.cli import WVN
from wvn_plugins.plugin.registry import PluginRegistry


GRID_PLUGIN = '''
"""A third-party subsampler: a regular grid of square cells."""
import torch
from pydantic import Field
from wvn_plugins import Params, Subsampler, hookimpl


class Grid(Subsampler):
    """Square cells of a regular grid."""

    name = "grid"
    needs_features = False

    class Params(Params):
        cells: int = Field(4, ge=1, description="cells per image side")

    def segment(self, image, features):
        h, w = image.shape[:2]
        c = self.params.cells
        rows = torch.arange(h) * c // h
        cols = torch.arange(w) * c // w
        return rows[:, None] * c + cols[None, :]


@hookimpl
def register_subsamplers(register):
    register(Grid)
'''

BROKEN_PLUGIN = '''
import a_module_that_does_not_exist_anywhere  # noqa: F401
'''

DUPLICATE_PLUGIN = '''
from wvn_plugins import Subsampler, hookimpl


class FakeSlic(Subsampler):
    """Claims a built-in name."""

    name = "slic"


@hookimpl
def register_subsamplers(register):
    register(FakeSlic)
'''


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A site folder holding three installed third-party plugin distributions."""
    root = tmp_path_factory.mktemp("thirdparty")
    site = root / "site"
    projects = [
        make_distribution(root, "wvn-grid", "wvn_grid", GRID_PLUGIN),
        make_distribution(root, "wvn-broken", "wvn_broken", BROKEN_PLUGIN, version="0.0.1"),
        make_distribution(root, "wvn-dupe", "wvn_dupe", DUPLICATE_PLUGIN, version="9.9"),
    ]
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(site), *map(str, projects)],
        check=True, capture_output=True, text=True,
    )
    assert list(site.glob("wvn_grid-1.2.3.dist-info/entry_points.txt"))
    return site


def wvn(site: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    environment = {k: v for k, v in os.environ.items() if not k.startswith("WVN_")}
    environment.update(PYTHONPATH=str(site), **env)
    return subprocess.run([WVN, *args], capture_output=True, text=True, env=environment, timeout=300)


def test_wvn_plugins_lists_third_party_with_distribution_version_and_params(site):
    result = wvn(site, "plugins", WVN_LOAD_PLUGINS="wvn-grid")
    assert result.returncode == 0, result.stderr
    assert "grid  [wvn-grid 1.2.3]  Square cells of a regular grid." in result.stdout
    assert "cells: int = 4  cells per image side" in result.stdout
    # the built-ins come through the same entry points, attributed to this project
    assert "slic  [wvn-plugins " in result.stdout


def test_json_listing_carries_params(site):
    result = wvn(site, "plugins", "--json", WVN_LOAD_PLUGINS="wvn-grid")
    listing = json.loads(result.stdout)
    grid = next(p for p in listing["subsampler"] if p["name"] == "grid")
    assert grid["distribution"] == "wvn-grid" and grid["version"] == "1.2.3"
    assert grid["params"]["cells"] == {"type": "int", "default": 4, "help": "cells per image side"}


def test_broken_plugin_is_reported_and_the_rest_still_load(site):
    result = wvn(site, "plugins", WVN_LOAD_PLUGINS="wvn-grid,wvn-broken")
    assert result.returncode == 0, result.stderr
    assert "wvn-broken 0.0.1 (entry point 'wvn_broken'): ModuleNotFoundError" in result.stdout
    assert "a_module_that_does_not_exist_anywhere" in result.stdout
    assert "grid  [wvn-grid 1.2.3]" in result.stdout
    assert "slic  [wvn-plugins " in result.stdout


def test_autoload_switch_hides_third_party_but_keeps_builtins(site):
    result = wvn(site, "plugins", WVN_DISABLE_PLUGIN_AUTOLOAD="1")
    assert result.returncode == 0, result.stderr
    assert "[wvn-grid" not in result.stdout.split("not loaded")[0]  # the built-in local_grid, global_grid stay
    assert "wvn-broken" not in result.stdout.split("not loaded")[0]
    assert "slic  [wvn-plugins " in result.stdout
    assert "not loaded" in result.stdout and "wvn-grid" in result.stdout


def test_load_plugins_restricts_to_named_distributions(site):
    result = wvn(site, "plugins", WVN_LOAD_PLUGINS="wvn-broken")
    assert "[wvn-grid" not in result.stdout
    assert "wvn-broken 0.0.1" in result.stdout


def test_load_plugins_naming_nothing_installed_says_so_with_the_nearest_name(site, tmp_path):
    hint = ("WVN_LOAD_PLUGINS names 'wvn-gird' (did you mean 'wvn-grid'?), 'nothing-like-it', which no installed "
            "plugin distribution is; installed plugin distributions: wvn-broken, wvn-dupe, wvn-grid")
    listing = wvn(site, "plugins", WVN_LOAD_PLUGINS="wvn-gird,nothing-like-it")
    assert listing.returncode == 0 and hint in listing.stdout and hint in listing.stderr
    assert json.loads(wvn(site, "plugins", "--json", WVN_LOAD_PLUGINS="wvn-gird").stdout)["unmatched"] == ["wvn-gird"]
    config = tmp_path / "grid.yaml"
    config.write_text("extends: offline\nsubsampler: grid\n")
    check = wvn(site, "config", "check", str(config), WVN_LOAD_PLUGINS="wvn-gird")
    assert check.returncode == 2 and "subsampler 'grid' is not available" in check.stderr
    assert "'wvn-gird' (did you mean 'wvn-grid'?)" in check.stderr.split("wvn: error:")[1]
    # names that are installed, in any spelling pip accepts, and the project itself, are no typo
    fine = wvn(site, "plugins", WVN_LOAD_PLUGINS="WVN_Grid,wvn-plugins")
    assert "WVN_LOAD_PLUGINS names" not in fine.stdout + fine.stderr and "grid  [wvn-grid 1.2.3]" in fine.stdout


def test_two_plugins_claiming_one_name_fail_only_where_the_name_is_used(site, tmp_path):
    listing = wvn(site, "plugins", WVN_LOAD_PLUGINS="wvn-dupe")
    assert listing.returncode == 0, listing.stderr
    assert "slic  [wvn-dupe 9.9]  Claims a built-in name.  [CLASH: unusable, see below]" in listing.stdout
    assert "slic  [wvn-plugins " in listing.stdout and "random  [wvn-plugins " in listing.stdout
    clash = "subsampler 'slic' is claimed by 2 plugins: distribution 'wvn-dupe' 9.9 and distribution 'wvn-plugins' "
    assert clash in listing.stdout
    as_json = json.loads(wvn(site, "plugins", "--json", WVN_LOAD_PLUGINS="wvn-dupe").stdout)
    assert as_json["clashes"] == [{"slot": "subsampler", "name": "slic", "distributions": ["wvn-dupe", "wvn-plugins"]}]
    uses_slic = wvn(site, "config", "check", "offline", WVN_LOAD_PLUGINS="wvn-dupe")
    assert uses_slic.returncode == 2 and clash in uses_slic.stderr
    assert "Traceback" not in uses_slic.stderr
    other = tmp_path / "random.yaml"
    other.write_text("extends: offline\nsubsampler: random\n")
    works = wvn(site, "config", "check", str(other), WVN_LOAD_PLUGINS="wvn-dupe")
    assert works.returncode == 0 and "subsampler=random" in works.stdout, works.stderr


def test_config_selecting_third_party_plugin_validates_and_builds(site, tmp_path):
    config = tmp_path / "grid.yaml"
    config.write_text("extends: offline\nsubsampler: {name: grid, params: {cells: 8}}\n")
    result = wvn(site, "config", "check", str(config), WVN_LOAD_PLUGINS="wvn-grid")
    assert result.returncode == 0, result.stderr
    assert "subsampler=grid" in result.stdout
    shown = wvn(site, "config", "show", str(config), WVN_LOAD_PLUGINS="wvn-grid").stdout
    assert "name: grid" in shown and "cells: 8" in shown
    assert "n_segments" not in shown  # slic's params do not leak into another plugin
    build = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(f"""
            import numpy as np
            from wvn_plugins.config import load_config
            from wvn_plugins.plugin.registry import get_registry
            config = load_config({str(config)!r})
            info = get_registry().get("subsampler", config.subsampler.name)
            plugin = info.build(config.subsampler.params)
            segments = plugin.segment(np.zeros((64, 48, 3), np.uint8), None)
            print(info.distribution, int(segments.max()) + 1, tuple(segments.shape))
        """)],
        capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(site), "WVN_LOAD_PLUGINS": "wvn-grid"},
    )
    assert build.stdout.split() == ["wvn-grid", "64", "(64,", "48)"], build.stderr
    # without the distribution the same config names the missing plugin and the choices
    missing = wvn(site, "config", "check", str(config), WVN_DISABLE_PLUGIN_AUTOLOAD="1")
    assert missing.returncode == 2
    assert "subsampler 'grid' is not available (plugin may not be installed)" in missing.stderr
    assert "random" in missing.stderr and "slic" in missing.stderr and "stego_knn" in missing.stderr


# --- in-process registry rules -------------------------------------------------------


class _Module:
    """Stands in for a plugin module: pluggy registers any object with hook functions."""

    def __init__(self, **hooks):
        for name, function in hooks.items():
            setattr(self, name, function)


def _registering(*classes):
    from wvn_plugins import hookimpl

    @hookimpl
    def register_subsamplers(register):
        for cls in classes:
            register(cls)

    return _Module(register_subsamplers=register_subsamplers)


def test_registering_a_non_subclass_is_recorded_as_failure():
    class NotAPlugin:
        name = "nope"

    registry = PluginRegistry()
    registry.add(_registering(NotAPlugin), "bad-dist", "1.0")
    assert registry.plugins["subsampler"] == {}
    (failure,) = registry.failures
    assert failure.distribution == "bad-dist" and "not a subclass" in failure.cause


def test_plugin_name_must_be_an_identifier():
    class Bad(Subsampler):
        name = "Bad Name"

    registry = PluginRegistry()
    registry.add(_registering(Bad), "bad-dist", "1.0")
    assert "expected a lower-case identifier" in registry.failures[0].cause


def test_same_name_twice_in_process_is_a_clash_that_only_its_users_meet():
    class A(Subsampler):
        name = "same"

    class B(Subsampler):
        name = "other"

    registry = PluginRegistry()
    registry.add(_registering(A), "first-dist", "1.0")
    registry.add(_registering(A, B), "second-dist", "2.0")
    assert registry.get("subsampler", "other").distribution == "second-dist"
    with pytest.raises(PluginError, match="'first-dist' 1.0 and distribution 'second-dist' 2.0"):
        registry.get("subsampler", "same")


def test_observer_errors_are_reported_not_raised():
    from wvn_plugins import hookimpl

    calls = []

    @hookimpl
    def on_run_finished(summary):
        calls.append(summary)

    @hookimpl
    def on_training_step(event):
        raise RuntimeError("disk full")

    registry = PluginRegistry()
    registry.add(_Module(on_run_finished=on_run_finished), "logger", "1")
    registry.add(_Module(on_training_step=on_training_step), "flaky", "1", name="flaky")
    assert registry.notify("on_run_finished", summary="done") == []
    assert calls == ["done"]
    assert registry.notify("on_training_step", event=None) == ["flaky: RuntimeError: disk full"]
