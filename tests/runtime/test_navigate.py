"""`wvn navigate`: the closed loop in the simulator, run for real on small worlds and short goals."""

import dataclasses
import json
import signal
import subprocess
import time
import types

import numpy as np
import pytest

from tests.support.cli import WVN, wvn
from wvn_plugins import Planner, hookimpl
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import InputError
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.runtime.navigate import Navigation, Scene, make_goals, navigate

SMALL = dict(world="park", seed=0, teach=30.0, size=(96, 72), progress=False)


@pytest.fixture(scope="module")
def across_mud():
    """A goal 10-30 m from the start whose straight line crosses the mud (the first goal `make_goals` picks)."""
    scene = Scene.make("park", 0, 30.0)
    goal = make_goals(scene, (0.0, 0.0), 1, 0)[0]
    assert scene.mud_on_line((0.0, 0.0), goal) > 5
    return goal


def test_the_oracle_drives_around_the_mud_that_geometry_drives_through(tmp_path, across_mud):
    config = load_config("offline")
    oracle = navigate(config, tmp_path / "oracle", baseline="oracle", goals=[across_mud], **SMALL)
    geometry = navigate(config, tmp_path / "geometry", baseline="geometry", goals=[across_mud], **SMALL)
    o, g = oracle["goals"][0], geometry["goals"][0]
    assert o["status"] == g["status"] == "reached" and o["collisions"] == g["collisions"] == 0
    assert g["mud_s"] > 2.0 and o["mud_s"] < 0.5 * g["mud_s"], (o["mud_s"], g["mud_s"])
    assert o["path_length_m"] >= o["straight_m"] - 0.6  # it drove there, not jumped
    assert oracle["summary"]["success_rate"] == 1.0 and oracle["finished"]
    assert {"mapping", "planning", "following", "loop"} <= set(oracle["timings_ms"])
    for name in ("goal_01.png", "frames_goal_01.png", "metrics.json", "navigate.json"):
        assert (tmp_path / "oracle" / name).stat().st_size > 1000 or name.endswith("json")


def test_the_dwa_planner_chosen_from_the_config_reaches_the_goal_beyond_the_mud_around_it(tmp_path, across_mud):
    config = load_config("offline", ["planner.name=dwa"])
    metrics = navigate(config, tmp_path / "dwa", baseline="oracle", goals=[across_mud], **SMALL)
    goal = metrics["goals"][0]
    assert metrics["plugins"]["planner"]["name"] == "dwa"
    assert goal["status"] == "reached" and goal["collisions"] == 0
    assert goal["mud_s"] < 1.0  # geometry's way through it spends more than 2 s there (the test above)
    assert goal["path_length_m"] < 1.3 * goal["straight_m"] + 2.0


def test_goals_outside_the_world_or_in_an_obstacle_are_refused_before_the_run(tmp_path):
    done = wvn("navigate", "offline", "--baseline", "oracle", "--teach", "30", "--goal", "500,3", "--out", tmp_path / "a")
    assert done.returncode == 2
    assert "--goal 1 = 500,3: outside the world, which spans x" in done.stderr
    assert not (tmp_path / "a").exists()  # refused before anything was written
    scene = Scene.make("park", 0, 30.0)
    r, c = np.argwhere(scene.obstacle)[0]
    trunk = tuple(scene.world.origin + np.array([c, r]) * 0.1)
    with pytest.raises(InputError, match=r"--goal 2 = .*: inside an obstacle or within 0.5 m of one \((trunk|bush|wall)"):
        Navigation(load_config("offline"), tmp_path / "b", baseline="oracle", goals=[(5.0, 0.0), trunk], **SMALL)
    assert not (tmp_path / "b").exists()


class Faulty(Planner):
    """Raises on its first plan, then returns a malformed path."""

    name = "faulty_for_tests"
    calls = 0

    def plan(self, grid, pose, goal):
        Faulty.calls += 1
        if Faulty.calls == 1:
            raise ZeroDivisionError("no plan today")
        return np.array([1.0, 2.0, 3.0])


@hookimpl
def register_planners(register):
    register(Faulty)


def test_a_failing_planner_is_named_the_robot_stops_and_the_run_goes_on(tmp_path):
    registry = get_registry()
    if "faulty_for_tests" not in registry.plugins["planner"]:
        module = types.ModuleType("faulty_planner")
        module.register_planners = register_planners  # type: ignore[attr-defined]
        registry.add(module, "wvn-faulty-tests", "0.1")
    config = load_config("offline", ["planner.name=faulty_for_tests"])
    metrics = navigate(config, tmp_path / "run", baseline="geometry", goals=[(5.0, 1.0), (6.0, 2.0)], **SMALL)
    first, second = metrics["goals"]
    assert first["status"] == second["status"] == "plugin_error"
    assert "planner 'faulty_for_tests' (distribution 'wvn-faulty-tests' 0.1) raised ZeroDivisionError: no plan today" \
        in first["message"]
    assert "returned an array of shape [3]" in second["message"] and "N x 2" in second["message"]
    assert first["path_length_m"] == second["path_length_m"] == 0.0  # the robot stopped at once
    assert metrics["finished"]


def test_a_camera_without_usable_intrinsics_is_named_the_robot_stops_and_the_run_goes_on(tmp_path):
    nav = Navigation(load_config("offline"), tmp_path / "run", baseline="oracle", goals=[(5.0, 1.0), (6.0, 2.0)], **SMALL)
    K = np.array(nav.cameras[0].K, float)
    K[0, 0], K[1, 1] = -K[0, 0], -K[1, 1]  # signs lost in calibration: the simulator still renders (upside down)
    nav.cameras = [dataclasses.replace(nav.cameras[0], K=K)]
    metrics = nav.run()
    first, second = metrics["goals"]
    assert first["status"] == second["status"] == "plugin_error"
    assert first["message"].startswith("mapper 'local_grid' (distribution 'wvn-plugins'")
    assert "camera 'front' has no usable intrinsics: K = [[-76.8, 0.0, 47.5]," in first["message"] and "fx, fy > 0" in first["message"]
    assert first["path_length_m"] == second["path_length_m"] == 0.0 and metrics["finished"]


def test_an_unreachable_goal_is_reported_after_a_bounded_search(tmp_path):
    config = load_config("offline", ["planner.params.max_expansions=1", "navigation.give_up_after=0.5"])
    begun = time.monotonic()
    metrics = navigate(config, tmp_path / "run", baseline="oracle", goals=[(12.0, 0.0)], **SMALL)
    goal = metrics["goals"][0]
    assert goal["status"] == "unreachable" and "found no path to 12,0 for 0.5 s" in goal["message"]
    assert goal["time_s"] < 2.0 and time.monotonic() - begun < 20


def test_ctrl_c_stops_cleanly_and_resume_continues_with_the_goal_not_done(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([WVN, "navigate", "offline", "--baseline", "oracle", "--teach", "30", "--size", "96x72",
                             "--goal", "2.5,0.3", "--goal", "5,0.8", "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (out / "state.npz").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    stopped = json.loads((out / "metrics.json").read_text())
    assert stopped["interrupted"] and not stopped["finished"] and len(stopped["goals"]) == 1
    assert "continue with wvn navigate --resume" in stdout
    done = wvn("navigate", "--resume", out, "--quiet")
    assert done.returncode == 0, done.stderr
    final = json.loads((out / "metrics.json").read_text())
    assert final["finished"] and [g["status"] for g in final["goals"]] == ["reached"] * 2
    assert final["goals"][0] == stopped["goals"][0]  # the goal done before is kept as it was
    with pytest.raises(InputError, match="every goal of that run is done"):
        Navigation.resume(out, progress=False)


@pytest.mark.slow  # about 27 s here: a demonstration, its replay and a drive
def test_the_learned_baseline_teaches_through_the_replay_and_drives_on_its_model(tmp_path):
    config = load_config("offline", ["image_size=[64, 64]"])
    metrics = navigate(config, tmp_path / "run", baseline="learned", goals=[(2.0, 0.2)],
                       **{**SMALL, "teach": 8.0})
    assert (tmp_path / "run/teach/run/model.pt").is_file() and (tmp_path / "run/teach/recording/states.csv").is_file()
    assert metrics["teach"]["training_steps"] > 0 and 0 <= metrics["teach"]["threshold"] <= 1
    assert metrics["goals"][0]["status"] == "reached"
    assert metrics["timings_ms"]["perception"]["n"] == metrics["timings_ms"]["mapping"]["n"] > 0  # each frame through the model
    assert metrics["online_training_steps"] is None  # navigation.learn_online is off by default


@pytest.mark.slow  # about 30 s here: as above, learning on while it drives
def test_learning_online_the_teach_phases_learner_keeps_training_while_the_robot_drives(tmp_path):
    import torch

    from wvn_plugins.learning.model_file import load_model

    config = load_config("offline", ["image_size=[64, 64]", "navigation.learn_online=true"])
    nav = Navigation(config, tmp_path / "run", baseline="learned", goals=[(2.0, 0.2)], **{**SMALL, "teach": 8.0})
    metrics = nav.run()
    assert metrics["goals"][0]["status"] == "reached"
    assert metrics["online_training_steps"] > 5
    assert nav.learner is not None and nav.learner.trainer.steps == metrics["teach"]["training_steps"] + \
        metrics["online_training_steps"]  # the teach phase's learner, continued
    assert nav.learner.last_state_t > 8.0  # states of the drive, after the demonstration's
    _, taught, _ = load_model(tmp_path / "run/teach/run/model.pt")
    now = dict(nav.model.named_parameters())
    assert any(not torch.equal(p, now[name]) for name, p in taught.named_parameters())  # the model it drives on moved on
