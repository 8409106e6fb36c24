"""Weighted round-robin over cameras (paper Sec. 3.2)."""

import numpy as np
import pytest

from wvn_plugins.runtime.scheduler import CameraScheduler
from wvn_plugins.core.types import Frame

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


def _state(t, x):
    from wvn_plugins.core.geometry import Pose
    from wvn_plugins.core.types import RobotState

    return RobotState(t=t, T_world_base=Pose.from_xyz_quat((x, 0, 0), (0, 0, 0, 1)))


def test_frames_wait_for_odometry_and_get_the_interpolated_pose():
    from wvn_plugins.runtime.scheduler import FramePoser

    skips = []
    poser = FramePoser(lambda cause, message: skips.append((cause, message)), max_gap=0.5)
    assert poser.add_state(_state(0.0, 0.0)) == []
    assert poser.add_frame(frame("front", 0.25)) == []  # odometry has not reached 0.25 s yet
    (posed,) = poser.add_state(_state(0.5, 1.0))
    assert posed.t == 0.25 and np.allclose(posed.T_world_base.translation, (0.5, 0, 0))
    assert poser.add_frame(frame("front", 0.25)) == [] and skips[-1][0] == "frame_time_backwards"
    poser.add_frame(frame("front", 1.0))
    assert poser.add_state(_state(2.0, 2.0)) == []  # 0.5 -> 2.0 s is a gap longer than max_gap
    assert skips[-1][0] == "no_pose" and "t = 1.0 s" in skips[-1][1]


def test_frame_poser_bounds_the_waiting_frames_and_round_trips():
    from wvn_plugins.runtime.scheduler import FramePoser

    skips = []
    poser = FramePoser(lambda cause, message: skips.append(cause), max_waiting=2)
    for t in (1.0, 1.1, 1.2):
        poser.add_frame(frame("front", t))
    assert skips == ["no_pose"] and [f.t for f in poser.waiting] == [1.1, 1.2]
    other = FramePoser(lambda cause, message: None)
    poser.add_state(_state(1.0, 0.0))
    other.load_state_dict(poser.state_dict())
    assert [f.t for f in other.waiting] == [1.1, 1.2] and other.last_frame_t == {"front": 1.2}
    assert [f.t for f in other.add_state(_state(1.15, 1.0))] == [1.1]
