"""Weighted round-robin over cameras (paper Sec. 3.2)."""

import numpy as np
import pytest

from wvn_plugins.scheduler import CameraScheduler
from wvn_plugins.types import Frame

IMAGE = np.zeros((2, 2, 3), np.uint8)


def frame(camera, t):
    return Frame(camera=camera, t=t, image=IMAGE)


def test_shares_follow_weights_and_interleave():
    scheduler = CameraScheduler({"front": 2, "rear": 1})
    order = []
    for i in range(9):
        scheduler.offer(frame("front", i))
        scheduler.offer(frame("rear", i))
        order.append(scheduler.next().camera)
    assert order.count("front") == 6 and order.count("rear") == 3
    assert "front front front" not in " ".join(order)  # interleaved, not in blocks


def test_only_waiting_cameras_are_served_and_newest_frame_wins():
    scheduler = CameraScheduler({"front": 1, "rear": 5})
    scheduler.offer(frame("front", 0.0))
    scheduler.offer(frame("front", 0.1))
    assert scheduler.superseded == 1
    taken = scheduler.next()
    assert (taken.camera, taken.t) == ("front", 0.1)
    assert scheduler.next() is None


def test_state_round_trip_continues_the_same_sequence():
    a = CameraScheduler({"a": 3, "b": 2, "c": 1})
    for _ in range(4):
        for name in "abc":
            a.offer(frame(name, 0))
        a.next()
    b = CameraScheduler({"a": 3, "b": 2, "c": 1})
    b.load_state_dict(a.state_dict())
    seq = []
    for s in (a, b):
        out = []
        for _ in range(12):
            for name in "abc":
                s.offer(frame(name, 0))
            out.append(s.next().camera)
        seq.append(out)
    assert seq[0] == seq[1]


def test_bad_weights():
    with pytest.raises(ValueError):
        CameraScheduler({"front": 0})
