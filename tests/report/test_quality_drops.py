"""benchmarks/quality.py's reading of the in-run drop: from the robot's first slip on (a recording on disk)."""

from __future__ import annotations

import numpy as np

from benchmarks.quality import drop_after_slip, first_slip, largest_drop
from wvn_plugins.core.geometry import Pose
from wvn_plugins.core.types import CameraInfo, RobotInfo, RobotState
from wvn_plugins.data.recording import RecordingWriter


def drive(path, slips):
    """States every 0.1 s for 10 s at 1 m/s commanded; within each (start, end) the robot makes 0.3 m/s."""
    camera = CameraInfo(name="front", width=8, height=6, K=(4.0, 0, 4, 0, 4.0, 3, 0, 0, 1),
                        T_base_camera=Pose.identity())
    with RecordingWriter(path, robot=RobotInfo(0.4, 0.8), cameras=[camera]) as writer:
        for i in range(101):
            t = 0.1 * i
            speed = 0.3 if any(a <= t < b for a, b in slips) else 1.0
            writer.add_state(RobotState(t=t, T_world_base=Pose.identity(), v=(speed, 0.0), cmd=(1.0, 0.0)))
        writer.add_frame("front", 0.0, np.zeros((6, 8, 3), np.uint8))
    return path


def test_the_first_slip_is_the_first_that_lasts_a_second(tmp_path):
    assert first_slip(drive(tmp_path / "a", [(2.0, 2.5), (6.0, 8.0)])) == 6.0  # half a second is a stumble
    assert first_slip(drive(tmp_path / "b", [])) is None


def test_the_drop_after_the_slip_leaves_out_the_frames_before_it(tmp_path):
    recording = drive(tmp_path / "a", [(8.0, 9.5)])
    aurocs = [0.9] * 8 + [0.2] * 3 + [0.9] * 5 + [0.7] * 3 + [0.9] * 5  # a frame a second: falls at 8-10 s, 16-18 s
    evaluation = {"t": list(range(len(aurocs))), "auroc": aurocs}
    assert largest_drop(aurocs) > 0.4
    assert np.isclose(drop_after_slip(evaluation, recording), largest_drop(aurocs[11:]))  # from 8 + 3 s on
    assert 0.1 < drop_after_slip(evaluation, recording) < 0.2
    assert drop_after_slip(evaluation, drive(tmp_path / "b", [])) is None
