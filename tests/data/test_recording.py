"""The recording reader and writer (SPEC section 5) on real folders written to disk."""

from __future__ import annotations

import io
import math

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image

from wvn_plugins.core.errors import RecordingError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.data.recording import Recording, RecordingWriter, RobotInfo
from wvn_plugins.core.types import CameraInfo, Frame, RobotState

W, H = 16, 12
K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])


def camera(name="front", **kw) -> CameraInfo:
    mount = Pose.from_list([0.3, 0.0, 0.6, -0.5, 0.5, -0.5, 0.5])
    return CameraInfo(name=name, width=W, height=H, K=K, T_base_camera=mount, **kw)


def images(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)]


def write(path, n_states=8, frame_times=(0.05, 0.1, 0.2), labels=True, rear=False):
    """A small recording: states every 0.05 s from t = 0, frames of `front` (and `rear`) at frame_times."""
    cams = [camera()] + ([camera("rear", use_for_training=False, weight=2)] if rear else [])
    with RecordingWriter(path, robot=RobotInfo(0.4, 0.8, base_height=0.5), cameras=cams, extra_columns=("wz",)) as w:
        for i in range(n_states):
            t = 0.05 * i
            pose = Pose.from_xyz_quat([0.1 * i, 0.02 * i, 0.0], [0, 0, math.sin(0.05 * i), math.cos(0.05 * i)])
            w.add_state(RobotState(t=t, T_world_base=pose, v=(0.9 + i / 100, -0.01 * i), cmd=(1.0, 0.0),
                                   extra={"wz": 0.1 * i}))
        for cam in cams:
            for t, image in zip(frame_times, images(len(frame_times), seed=len(cam.name))):
                w.add_frame(cam.name, t, image)
                if labels:
                    w.add_label(cam.name, t, np.where(image[..., 0] > 127, 255, 0).astype(np.uint8))
    return path


def edit_line(path, line, new):
    lines = path.read_text().splitlines()
    lines[line - 1] = new
    path.write_text("\n".join(lines) + "\n")


def edit_yaml(path, change):
    meta = yaml.safe_load((path / "recording.yaml").read_text())
    change(meta)
    (path / "recording.yaml").write_text(yaml.safe_dump(meta))


def raises(path, *fragments):
    with pytest.raises(RecordingError) as info:
        rec = Recording(path)
        for _ in rec.events():
            pass
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))
    return str(info.value)


# --- round trip ------------------------------------------------------------------------


def test_round_trip_keeps_every_value(tmp_path):
    path = write(tmp_path / "rec", rear=True)
    rec = Recording(path)
    assert rec.robot == RobotInfo(0.4, 0.8, 0.5)
    front, rear = rec.cameras["front"], rec.cameras["rear"]
    assert (front.width, front.height, front.use_for_training, front.weight) == (W, H, True, 1)
    assert (rear.use_for_training, rear.weight) == (False, 2)
    np.testing.assert_array_equal(front.K, K)
    np.testing.assert_allclose(front.T_base_camera.matrix, camera().T_base_camera.matrix, atol=1e-12)

    states = list(rec.states())
    assert rec.state_count == len(states) == 8
    s = states[3]
    assert s.t == pytest.approx(0.15) and s.v == (0.93, -0.03) and s.cmd == (1.0, 0.0)
    assert dict(s.extra) == {"wz": pytest.approx(0.3)}
    np.testing.assert_allclose(s.T_world_base.translation, [0.3, 0.06, 0.0])
    np.testing.assert_allclose(s.T_world_base.to_list()[3:], [0, 0, math.sin(0.15), math.cos(0.15)], atol=1e-12)

    frames = list(rec.frames("front"))
    assert [f.t for f in frames] == [0.05, 0.1, 0.2] and rec.frame_count("front") == 3
    for frame, image in zip(frames, images(3, seed=5)):
        np.testing.assert_array_equal(frame.image, image)  # PNG is lossless, and RGB stays RGB
    label = rec.label_for("front", 0.1)
    np.testing.assert_array_equal(label, np.where(frames[1].image[..., 0] > 127, 255, 0))
    assert rec.label_for("front", 0.15) is None and rec.has_labels("rear")


def test_events_merge_all_streams_by_time_states_first(tmp_path):
    rec = Recording(write(tmp_path / "rec", rear=True))
    events = list(rec.events())
    assert len(events) == 8 + 3 + 3
    times = [e.t for e in events]
    assert times == sorted(times)
    at_01 = [(type(e).__name__, getattr(e, "camera", "")) for e in events if e.t == 0.1]
    assert at_01 == [("RobotState", ""), ("Frame", "front"), ("Frame", "rear")]
    assert isinstance(events[-1], RobotState) and events[-1].t == pytest.approx(0.35)


def test_encoded_jpeg_is_written_as_is(tmp_path):
    buffer = io.BytesIO()
    Image.fromarray(images(1)[0]).save(buffer, format="JPEG", quality=90)
    with RecordingWriter(tmp_path / "rec", robot=RobotInfo(0.3, 0.8), cameras=[camera()]) as w:
        w.add_state(RobotState(t=0.0, T_world_base=Pose.identity(), v=(0, 0), cmd=(0, 0)))
        file = w.add_frame("front", 0.0, buffer.getvalue())
    assert file.suffix == ".jpg" and file.read_bytes() == buffer.getvalue()
    frame = next(Recording(tmp_path / "rec").frames("front"))
    decoded = np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert("RGB"))
    assert np.abs(frame.image.astype(int) - decoded).max() <= 2  # libjpeg vs cv2's decoder
    assert Recording(tmp_path / "rec").robot.base_height == 0.0


def test_writer_refuses_what_the_reader_would(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(RecordingError, match="not an empty folder"):
        RecordingWriter(tmp_path / "full", robot=RobotInfo(0.3, 0.8), cameras=[camera()])
    with RecordingWriter(tmp_path / "rec", robot=RobotInfo(0.3, 0.8), cameras=[camera()]) as w:
        w.add_state(RobotState(t=1.0, T_world_base=Pose.identity(), v=(0, 0), cmd=(0, 0)))
        with pytest.raises(RecordingError, match=r"t = 0.5 after t = 1.0"):
            w.add_state(RobotState(t=0.5, T_world_base=Pose.identity(), v=(0, 0), cmd=(0, 0)))
        with pytest.raises(RecordingError, match=r"shape \(12, 16, 3\)"):
            w.add_frame("front", 1.0, np.zeros((10, 10, 3), np.uint8))
        with pytest.raises(RecordingError, match="no frame was added at that time"):
            w.add_label("front", 3.0, np.zeros((H, W), np.uint8))
    with pytest.raises(RecordingError, match="fx = 0.0"):
        bad = CameraInfo(name="front", width=W, height=H, K=np.diag([0.0, 1, 1]), T_base_camera=Pose.identity())
        RecordingWriter(tmp_path / "rec2", robot=RobotInfo(0.3, 0.8), cameras=[bad])


# --- validation on open ----------------------------------------------------------------


def test_missing_recording_yaml(tmp_path):
    path = write(tmp_path / "rec")
    (path / "recording.yaml").unlink()
    raises(path, str(path / "recording.yaml"), "missing")


@pytest.mark.parametrize("version, shown", [(2, "version = 2"), (None, "version = None"), ("1", "version = '1'")])
def test_wrong_or_missing_version(tmp_path, version, shown):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m.update(version=version) if version is not None else m.pop("version"))
    raises(path, "recording.yaml", shown, "expected 1")


def test_missing_camera_folder(tmp_path):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m["cameras"].update(left=m["cameras"]["front"]))
    raises(path, str(path / "images" / "left"), "camera 'left'")


def test_index_names_a_missing_file(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "images/front/index.csv", 3, "0.1,gone.png")
    raises(path, "images/front/index.csv line 3", "'gone.png'", "does not exist")


def test_index_rows_out_of_time_order(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "images/front/index.csv", 4, "0.07,000002.png")
    raises(path, "images/front/index.csv line 4", "t = 0.07", "previous row's t = 0.1", "time order")


def test_file_that_is_no_image_fails_on_open(tmp_path):
    path = write(tmp_path / "rec")
    (path / "images/front/000001.png").write_text("not an image")
    raises(path, "images/front/index.csv line 3", "000001.png", "not a readable image", "PNG or JPEG")


def test_image_of_the_wrong_size_fails_on_open(tmp_path):
    path = write(tmp_path / "rec")
    cv2.imwrite(str(path / "images/front/000001.png"), np.zeros((5, 7, 3), np.uint8))
    raises(path, "000001.png", "7x5", f"expected a PNG or JPEG image of {W}x{H}")


def test_undecodable_image_is_reported_per_file_while_streaming(tmp_path):
    path = write(tmp_path / "rec")
    file = path / "images/front/000001.png"
    file.write_bytes(file.read_bytes()[:60])  # the header survives, the pixels do not
    rec = Recording(path)  # headers only: open succeeds
    with pytest.raises(RecordingError, match=r"000001.png \(named by .*index.csv line 3\) does not decode"):
        list(rec.frames("front"))
    skipped = []
    frames = [e for e in rec.events(on_error=skipped.append) if isinstance(e, Frame)]
    assert [f.t for f in frames] == [0.05, 0.2]
    assert len(skipped) == 1 and "000001.png" in str(skipped[0])


@pytest.mark.parametrize("K, fragment", [
    ([20.0, 0, 7.5, 0, 20.0, 5.5, 0, 0], "got 8 numbers; expected 9"),
    ([0.0, 0, 7.5, 0, 20.0, 5.5, 0, 0, 1], "fx = 0.0"),
    ("eye", "K = 'eye'"),
    ([20.0, 0, 7.5, 0, 20.0, 5.5, 1, 0, 1], "bottom rows"),
])
def test_bad_intrinsics(tmp_path, K, fragment):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m["cameras"]["front"].update(K=K))
    raises(path, "recording.yaml", "cameras.front.K", fragment)


def test_camera_mount_with_zero_quaternion(tmp_path):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m["cameras"]["front"].update(T_base_camera=[0, 0, 0.5, 0, 0, 0, 0]))
    raises(path, "cameras.front.T_base_camera", "zero norm", "[0.0, 0.0, 0.0, 0.0]")


@pytest.mark.parametrize("key, value, fragment", [
    ("width", 0, "cameras.front.width = 0"),
    ("use_for_training", "yes", "cameras.front.use_for_training = 'yes'"),
    ("weight", 0.5, "cameras.front.weight = 0.5"),
    ("focal", 3, "unknown key(s) ['focal']"),
])
def test_bad_camera_keys(tmp_path, key, value, fragment):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m["cameras"]["front"].update({key: value}))
    raises(path, fragment)


def test_robot_keys(tmp_path):
    path = write(tmp_path / "rec")
    edit_yaml(path, lambda m: m["robot"].update(base_height="high"))
    raises(path, "robot.base_height = 'high'")
    edit_yaml(path, lambda m: m["robot"].pop("footprint_width"))
    raises(path, "robot.footprint_width is missing")


def test_states_missing_column(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "states.csv", 1, "t,x,y,z,qx,qy,qz,qw,vy,cmd_vx,cmd_vy,wz")
    raises(path, "states.csv line 1", "missing column(s) ['vx']")


def test_states_non_numeric_cell(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "states.csv", 4, "0.15,0.3,0.06,0.0,0,0,0,1,0.9,0.0,abc,0.0,0.3")
    raises(path, "states.csv line 4", "column 'cmd_vx' = 'abc'", "expected a finite number")


def test_states_time_goes_back(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "states.csv", 5, "0.01,0.3,0.06,0.0,0,0,0,1,0.9,0.0,1.0,0.0,0.3")
    raises(path, "states.csv line 5", "t = 0.01", "previous row's t = 0.1")


def test_states_zero_quaternion(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "states.csv", 3, "0.05,0.3,0.06,0.0,0,0,0,0,0.9,0.0,1.0,0.0,0.3")
    raises(path, "states.csv line 3", "zero norm")


def test_states_row_of_the_wrong_length(tmp_path):
    path = write(tmp_path / "rec")
    edit_line(path / "states.csv", 6, "0.25,0.3")
    raises(path, "states.csv line 6", "2 cells", "expected 13")


def test_labels_are_checked_on_open(tmp_path):
    path = write(tmp_path / "rec")
    cv2.imwrite(str(path / "labels/front/000002.png"), np.zeros((H, W, 3), np.uint8))
    raises(path, "labels/front/index.csv line 4", "000002.png", "8-bit single-channel PNG")
    path = write(tmp_path / "rec2")
    edit_line(path / "labels/front/index.csv", 2, "0.06,000000.png")
    raises(path, "labels/front/index.csv line 2", "t = 0.06", "no frame at that time")
