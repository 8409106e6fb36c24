"""Observers in the config (issue 18 item 16): a place under `observers:` with enabled and params, checked
like a slot's; which observers a run builds; and `wvn plugins` lists them."""

from __future__ import annotations

import json
import types

import pytest
from pydantic import Field

from wvn_plugins import ConfigError, Observer, Params, hookimpl
from wvn_plugins.cli import main as wvn
from wvn_plugins.config import load_config
from wvn_plugins.pipeline.build import build_observers
from wvn_plugins.plugin.registry import PluginRegistry, get_registry


class Probe(Observer):
    """Keeps what it is told."""

    name = "probe"

    class Params(Params):
        every: int = Field(1, ge=1, description="keep every n-th frame")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.calls: list[tuple[str, object]] = []

    def on_training_step(self, event):
        self.calls.append(("step", event))


def registry_with_probe() -> PluginRegistry:
    """The installed plugins (built-ins) plus a Probe class observer and a module observer 'ticker'."""
    registry = PluginRegistry()
    registry.load_entry_points()
    module = types.ModuleType("probe_plugin")
    module.register_observers = hookimpl(lambda register: register(Probe))
    registry.add(module, "probe-dist", "0.3")
    ticker = types.ModuleType("ticker")
    ticker.on_training_step = hookimpl(lambda event: ticks.append(event))
    registry.add(ticker, "ticker-dist", "1.0", name="ticker-dist:ticker")
    return registry


ticks: list = []


def test_an_observers_params_are_validated_like_a_slots():
    registry = registry_with_probe()
    config = load_config("offline", ["observers.probe.params.every=3"], registry=registry)
    assert config.observers["probe"].enabled and config.observers["probe"].params == {"every": 3}
    with pytest.raises(ConfigError, match=r"unknown key 'observers\.probe\.params\.evry'.*valid keys of plugin "
                                          r"'probe': every"):
        load_config("offline", ["observers.probe.params.evry=3"], registry=registry)
    with pytest.raises(ConfigError, match=r"observers\.probe\.params\.every .*= 0.*greater than or equal to 1"):
        load_config("offline", ["observers.probe.params.every=0"], registry=registry)


def test_an_unknown_observer_or_params_for_a_module_observer_are_errors_naming_what_is_installed():
    registry = registry_with_probe()
    with pytest.raises(ConfigError, match=r"observers\.prboe .*--set observers\.prboe\.enabled=true.*no observer "
                                          r"'prboe' is installed; installed observers: probe, rerun, ticker"):
        load_config("offline", ["observers.prboe.enabled=true"], registry=registry)
    with pytest.raises(ConfigError, match=r"observer 'ticker' \(distribution 'ticker-dist' 1.0\) is a module of "
                                          r"hooks and takes no params"):
        load_config("offline", ["observers.ticker.params.x=1"], registry=registry)


def test_a_run_builds_only_the_observers_its_config_enables():
    registry = registry_with_probe()
    default = build_observers(load_config("offline", registry=registry), registry)
    assert default.built == []  # an Observer class is off unless enabled
    enabled = build_observers(load_config("offline", ["observers.probe.params.every=2"], registry=registry), registry)
    (probe,) = enabled.built
    assert isinstance(probe, Probe) and probe.params.every == 2
    assert "distribution 'probe-dist' 0.3" in probe.context.origin

    ticks.clear()
    assert enabled.notify("on_training_step", event="step 1") == []
    assert probe.calls == [("step", "step 1")] and ticks == ["step 1"]  # the module observer is on by default
    off = build_observers(load_config("offline", ["observers.ticker.enabled=false", "observers.probe.enabled=false"],
                                      registry=registry), registry)
    assert off.built == [] and off.notify("on_training_step", event="step 2") == []
    assert ticks == ["step 1"]  # turned off: not called


def test_an_observer_that_raises_is_reported_with_its_name_and_distribution():
    class Broken(Probe):
        name = "broken"

        def on_training_step(self, event):
            raise OSError("no space left on device")

    registry = registry_with_probe()
    module = types.ModuleType("broken_plugin")
    module.register_observers = hookimpl(lambda register: register(Broken))
    registry.add(module, "broken-dist", "2.0")
    observers = build_observers(load_config("offline", ["observers.broken.enabled=true"], registry=registry), registry)
    assert observers.notify("on_training_step", event=None) == [
        "observer 'broken' (distribution 'broken-dist' 2.0): OSError: no space left on device"]


def test_an_enabled_observer_whose_extra_is_missing_says_which_pip_command_installs_it(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` now fails as where rerun-sdk is not installed
    registry = get_registry()
    config = load_config("offline", ["observers.rerun.enabled=true"])
    with pytest.raises(Exception, match=r"observer 'rerun' needs rerun-sdk, which is not installed.*"
                                        r"pip install 'wvn-plugins\[viz\]'"):
        build_observers(config, registry)


def test_wvn_plugins_lists_the_observers_with_their_params(capsys):
    assert wvn(["plugins", "--json"]) == 0
    (rerun,) = [entry for entry in json.loads(capsys.readouterr().out)["observer"] if entry["name"] == "rerun"]
    assert rerun["distribution"] == "wvn-plugins" and rerun["enabled_by_default"] is False
    assert {"path", "connect", "image_every"} <= set(rerun["params"])
    assert wvn(["plugins"]) == 0
    text = capsys.readouterr().out
    assert "observer:\n  rerun  [wvn-plugins" in text and "[off unless observers.rerun.enabled: true]" in text
