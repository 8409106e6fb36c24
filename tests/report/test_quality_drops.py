"""benchmarks/quality.py's reading of the in-run drop once the robot has walked every ground of its drive."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.quality import drop_after_walks, first_walks, largest_drop
from wvn_plugins.data.recording import Recording
from wvn_plugins.data.sim import make_world, simulate
from wvn_plugins.data.worlds import family


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "park"
    simulate(path, world="park", seed=0, duration=40, fps=1, heldout=1)
    return path


def test_first_walks_are_when_the_base_first_stood_a_second_on_each_ground(drive):
    walks = first_walks(drive, "park", 0, 40)
    assert walks["path"] == 0.0 and "mud" in walks  # the drive starts on the path and crosses mud once
    states = list(Recording(drive).states())
    ground = make_world(0, 40.0, "park").terrain(np.array([s.T_world_base.matrix[:2, 3] for s in states]))
    times = np.array([s.t for s in states])
    for name, t in walks.items():
        cls = next(c for c, spec in family("park").class_table().items() if spec["name"] == name)
        held = (times >= t) & (times <= t + 1.0)
        assert (ground[held] == cls).all()  # on it for the whole second from then
        assert not any((ground[(times >= a) & (times <= a + 1.0)] == cls).all()
                       for a in times[(times < t) & (ground == cls)])  # and never a whole second before


def test_the_drop_leaves_out_the_frames_before_the_last_ground_was_walked():
    aurocs = [0.9] * 8 + [0.2] * 3 + [0.9] * 5 + [0.7] * 3 + [0.9] * 5  # a frame a second: falls at 8-10 s, 16-18 s
    evaluation = {"t": list(range(len(aurocs))), "auroc": aurocs}
    assert largest_drop(aurocs) > 0.4
    got = drop_after_walks(evaluation, {"path": 0.0, "mud": 8.0})
    assert np.isclose(got, largest_drop(aurocs[11:])) and 0.1 < got < 0.2  # from 8 + 3 s on
    assert drop_after_walks(evaluation, {}) is None
