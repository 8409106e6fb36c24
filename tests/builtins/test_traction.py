"""The traction score on ANYmal's real twists, its stream pairing, bad input and checkpointing."""

import json
import math
import warnings

import numpy as np
import pytest
from pydantic import Field, ValidationError
from scipy.special import expit

from wvn_builtins.scores.traction import TractionScore
from wvn_plugins import hookimpl
from wvn_plugins.core.errors import InputError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.plugin.interfaces import Params, Score
from wvn_plugins.plugin.registry import PluginRegistry, get_registry
from wvn_plugins.core.types import RobotState, ScoredState

from tests.support.assets import ASSETS
RELEASE = dict(filter="per_sample", pairing="nearest")
POSE = Pose.identity()


def read_twist(name):
    data = np.genfromtxt(ASSETS / name, delimiter=",", skip_header=1, dtype=np.float64)
    return data[:, 0] + data[:, 1] * 1e-9, data[:, 2:4]


@pytest.fixture(scope="module")
def anymal():
    """The two real streams merged in time order; t from the first measured sample."""
    t_meas, v_meas = read_twist("current_robot_twist_short.csv")
    t_cmd, v_cmd = read_twist("desired_robot_twist_short.csv")
    t0 = t_meas[0]
    samples = [(t - t0, 1, RobotState(t - t0, POSE, v=tuple(v))) for t, v in zip(t_meas, v_meas)]
    samples += [(t - t0, 0, RobotState(t - t0, cmd=tuple(v))) for t, v in zip(t_cmd, v_cmd)]
    samples.sort(key=lambda s: s[:2])
    return [s[2] for s in samples]


def run(score, states):
    out = []
    for state in states:
        out += score.update(state)
    return out + score.flush()


def trace(params, states):
    out = run(TractionScore(TractionScore.Params(**params)), states)
    return np.array([s.t for s in out]), np.array([s.tau for s in out])


def test_release_configuration_reproduces_the_release_trace(anymal):
    reference = np.loadtxt(ASSETS / "reference_tau_release.csv", delimiter=",", comments="#")
    t, tau = trace(RELEASE, anymal)
    np.testing.assert_allclose(t, reference[:, 0], atol=1e-5)
    assert np.abs(tau - reference[:, 1]).max() < 0.01



def test_the_release_learning_nodes_10_hz_is_the_release_filter_on_the_samples_it_takes(anymal):
    """Its supervision callback takes a robot state only 0.1 s or more after the last one it took."""
    taken, last = [], None
    for state in anymal:
        if state.v is not None:
            if last is not None and state.t - last < 0.1:
                continue
            last = state.t
        taken.append(state)
    t, tau = trace(dict(RELEASE, rate=10.0), anymal)
    t_taken, tau_taken = trace(RELEASE, taken)
    np.testing.assert_array_equal(t, t_taken)
    np.testing.assert_array_equal(tau, tau_taken)
    assert np.diff(t).min() >= 0.1 and 440 < len(t) < 470  # 46 s at 10 Hz
    reference = np.loadtxt(ASSETS / "reference_tau_release.csv", delimiter=",", comments="#")
    on_reference = np.interp(t, reference[:, 0], reference[:, 1])
    assert t[0] == pytest.approx(reference[0, 0], abs=1e-5) and tau[0] == pytest.approx(reference[0, 1], abs=1e-5)
    assert np.abs(tau - on_reference).mean() > 0.1  # what the node scores is not the 400 Hz trace
    stuck = (t >= 20) & (t <= 25)
    assert tau[stuck].std() < 0.5 * reference[(reference[:, 0] >= 20) & (reference[:, 0] <= 25), 1].std()
    t_aware, tau_aware = trace({}, anymal)  # the default: the release filter's smoothing at 0.1 s, at any rate
    assert np.abs(np.interp(t, t_aware, tau_aware) - tau).mean() < 0.02

def test_shipped_default_tracks_and_detects_getting_stuck(anymal):
    t, tau = trace({}, anymal)
    window = lambda a, b: np.median(tau[(t >= a) & (t <= b)])  # noqa: E731
    assert window(2, 8) > 0.95
    assert window(20, 25) < 0.2
    assert window(30, 34) < 0.2


def test_time_aware_filter_is_steadier_than_the_per_sample_one(anymal):
    _, per_sample = trace(RELEASE, anymal)
    t, time_aware = trace({}, anymal)
    for a, b in [(2, 8), (20, 25)]:
        w = (t >= a) & (t <= b)
        assert np.diff(time_aware[w]).std() < 0.2 * np.diff(per_sample[w]).std()


def test_time_aware_filter_does_not_depend_on_the_sample_rate(anymal):
    """Every second sample dropped (200 Hz): the time-aware trace barely moves, the release one does."""
    half = [s for i, s in enumerate(anymal) if s.cmd is not None or i % 2 == 0]
    t_full, full = trace({}, anymal)
    t_half, halved = trace({}, half)
    on_half = np.interp(t_half, t_full, full)
    _, release_full = trace(RELEASE, anymal)
    _, release_half = trace(RELEASE, half)
    assert np.abs(halved - on_half).mean() < 0.02
    assert np.abs(release_half - np.interp(t_half, t_full, release_full)).mean() > 2 * np.abs(halved - on_half).mean()


def measured(t, v, pose=POSE):
    return RobotState(t, pose, v=v)


def test_nearest_pairing_waits_for_the_next_command_and_latest_does_not():
    # a measurement of (0, 0) at 0.25 s between commands (1, 0) at 0 s and (0, 0) at 0.4 s
    nearest = TractionScore(TractionScore.Params(pairing="nearest"))
    assert nearest.update(RobotState(0.0, cmd=(1.0, 0.0))) == []
    assert nearest.update(measured(0.25, (0.0, 0.0))) == []  # the next command may be nearer
    (scored,) = nearest.update(RobotState(0.4, cmd=(0.0, 0.0)))
    assert scored.t == 0.25 and scored.tau == pytest.approx(expit(20 * 0.25))  # zero error: x stays 0

    latest = TractionScore(TractionScore.Params(pairing="latest"))
    latest.update(RobotState(0.0, cmd=(1.0, 0.0)))
    (scored,) = latest.update(measured(0.25, (0.0, 0.0)))  # paired with (1, 0) at once
    x = 0.5 * (0.1 + 0.1) / (0.1 + 0.1 + 10.0)  # one Kalman step on error 1/2 (1^2 + 0^2)
    assert scored.tau == pytest.approx(expit(-20 * (x - 0.25)))


def test_nearest_pairing_releases_a_measurement_once_no_nearer_command_can_come():
    score = TractionScore()
    score.update(RobotState(0.0, cmd=(0.5, 0.0)))
    assert score.update(measured(0.4, (0.5, 0.0))) == []
    assert score.update(RobotState(0.79)) == []  # a command at 0.79 s would be nearer
    assert len(score.update(RobotState(0.8))) == 1  # a tie goes to the earlier command


def test_a_sample_with_both_velocities_is_scored_at_once():
    score = TractionScore()
    (scored,) = score.update(RobotState(0.0, POSE, v=(0.5, 0.0), cmd=(0.5, 0.0)))
    assert scored.tau == pytest.approx(expit(5.0))
    assert scored.T_world_base is POSE


def test_measurements_without_a_command_in_reach_are_dropped_and_counted():
    score = TractionScore(TractionScore.Params(max_pair_gap=0.5))
    with pytest.warns(RuntimeWarning, match=r"measurement at t = 0.0 s has no command within max_pair_gap"):
        for i in range(10):
            assert score.update(measured(0.1 * i, (0.1, 0.0))) == []
    assert len(score._pending) <= 6  # the stale ones do not pile up
    assert score.flush() == []
    assert score.skipped["no_command"] == 10


def test_non_finite_velocities_are_skipped_counted_and_never_reach_tau(anymal):
    clean = anymal[:4000]
    dirty = list(clean)
    bad_v = [i for i, s in enumerate(clean) if s.v is not None][100:130:3]
    bad_cmd = [i for i, s in enumerate(clean) if s.cmd is not None][200:220:4]
    for i in bad_v:
        dirty[i] = RobotState(clean[i].t, POSE, v=(math.nan, 0.0))
    for i in bad_cmd:
        dirty[i] = RobotState(clean[i].t, cmd=(0.0, math.inf))
    score = TractionScore()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = run(score, dirty)
    assert score.skipped["v_not_finite"] == len(bad_v) and score.skipped["cmd_not_finite"] == len(bad_cmd)
    assert [str(w.message).split(";")[0] for w in caught] == [
        f"traction score: measured velocity (nan, 0.0) at t = {clean[bad_v[0]].t} s is not finite",
        f"traction score: commanded velocity (0.0, inf) at t = {clean[bad_cmd[0]].t} s is not finite",
    ]
    dropped = set(bad_v) | set(bad_cmd)
    expected = run(TractionScore(), [s for i, s in enumerate(clean) if i not in dropped])
    assert np.all(np.isfinite([s.tau for s in got]))
    np.testing.assert_array_equal([s.tau for s in got], [s.tau for s in expected])


def test_time_going_backwards_is_rejected_naming_both_times():
    score = TractionScore()
    score.update(RobotState(2.5, cmd=(0.0, 0.0)))
    with pytest.raises(InputError, match=r"t = 2\.4 s comes after one at t = 2\.5 s"):
        score.update(RobotState(2.4, cmd=(0.0, 0.0)))


def test_samples_without_a_pose_update_the_filter_but_emit_nothing(anymal):
    states = anymal[:3000]
    unposed = {i for i, s in enumerate(states) if s.v is not None and i % 5 == 0}
    stripped = [RobotState(s.t, None, v=s.v) if i in unposed else s for i, s in enumerate(states)]
    score = TractionScore()
    got = run(score, stripped)
    full = run(TractionScore(), states)
    assert score.skipped["no_pose"] == len(unposed) == len(full) - len(got)
    kept = {s.t: s.tau for s in full}
    assert all(s.tau == kept[s.t] for s in got)


def test_checkpoint_resume_continues_exactly(anymal):
    states = anymal[:3000]
    whole = run(TractionScore(), states)
    first = TractionScore()
    head = [x for s in states[:1501] for x in first.update(s)]  # stops with a measurement pending
    assert first._pending
    saved = json.loads(json.dumps(first.state_dict()))  # plain numbers and lists only
    resumed = TractionScore()
    resumed.load_state_dict(saved)
    tail = run(resumed, states[1501:])
    assert [(s.t, s.tau) for s in head + tail] == [(s.t, s.tau) for s in whole]


def test_every_constant_is_a_declared_validated_parameter():
    fields = TractionScore.Params.model_fields
    for name in ["k", "v_thr", "process_noise", "measurement_noise", "x0", "p0", "huber_delta", "tau_min", "tau_max"]:
        assert fields[name].description
    with pytest.raises(ValidationError, match="tau_min = 0.9 must not exceed tau_max = 0.5"):
        TractionScore.Params(tau_min=0.9, tau_max=0.5)
    with pytest.raises(ValidationError, match="pairing"):
        TractionScore.Params(pairing="interpolate")
    steep = TractionScore(TractionScore.Params(k=5.0, v_thr=0.1))
    (scored,) = steep.update(RobotState(0.0, POSE, v=(0.0, 0.0), cmd=(0.0, 0.0)))
    assert scored.tau == pytest.approx(expit(5.0 * 0.1))


def test_traction_is_registered_through_its_entry_point():
    info = get_registry().get("score", "traction")
    assert info.cls is TractionScore and info.distribution == "wvn-plugins"
    assert isinstance(info.build({"filter": "per_sample"}), TractionScore)


class OperatorFlag(Score):
    """Binary operator signal: the operator marks terrain as bad with a button."""

    name = "operator_flag"

    class Params(Params):
        bad_tau: float = Field(0.05, ge=0, le=1, description="tau while the button is held")

    def update(self, state):
        if state.T_world_base is None or "button" not in state.extra:
            return []
        return [ScoredState(state.t, state.T_world_base, self.params.bad_tau if state.extra["button"] else 1.0)]


class AcmeScores:
    @hookimpl
    def register_scores(self, register):
        register(OperatorFlag)


def test_a_third_party_score_plugs_in_without_touching_the_core():
    registry = PluginRegistry()
    registry.add(AcmeScores(), distribution="acme-scores", version="1.0")
    score = registry.get("score", "operator_flag").build({"bad_tau": 0.1})
    taus = [s.tau for t, b in [(0.0, 0), (0.1, 1), (0.2, 0)] for s in score.update(RobotState(t, POSE, extra={"button": b}))]
    assert taus == [1.0, 0.1, 1.0]
    assert registry.get("score", "operator_flag").distribution == "acme-scores"
