"""`wvn convert` on real bags of both ROS versions, written with rosbags' own writers."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from wvn_plugins.data.convert import convert
from wvn_plugins.core.errors import ConfigError, RecordingError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.data.recording import Recording

T0 = 1_700_000_000.0  # epoch-like stamps: recordings keep absolute times
W, H = 32, 24
K = [40.0, 0, 15.5, 0, 40.0, 11.5, 0, 0, 1]
CAMERA_LINK = Pose.from_xyz_quat([0.3, 0.0, 0.5], [0, math.sin(math.radians(10)), 0, math.cos(math.radians(10))])
OPTICAL = Pose.from_xyz_quat([0, 0, 0], [-0.5, 0.5, -0.5, 0.5])  # ROS camera_link -> optical (z forward, y down)
IMU = Pose.from_xyz_quat([0.2, 0.1, 0.0], [0, 0, 0, 1])  # base -> imu: a pure offset

TOPICS = {
    "odometry": "/odom",
    "command": "/cmd_vel",
    "robot": {"footprint_width": 0.5, "footprint_length": 0.9, "base_height": 0.45},
    "cameras": {
        "front": {"image": "/front/image/compressed", "camera_info": "/front/camera_info"},
        "rear": {"image": "/rear/image_raw", "camera_info": "/rear/camera_info", "frame": "rear_optical",
                 "use_for_training": False, "weight": 2},
    },
}


def odometry(k):
    """Ground truth of odometry message k (50 Hz): t, position, yaw, body twist vx, vy, wz."""
    t = 0.02 * k
    return t, (0.8 * t, 0.1 * t, 0.0), 0.1 * t, (0.8 + 0.001 * k, 0.05, 0.1)


def pictures(n, seed):
    rng = np.random.default_rng(seed)
    return [cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 1.0) for _ in range(n)]


def jpegs():
    return [cv2.imencode(".jpg", cv2.cvtColor(p, cv2.COLOR_RGB2BGR))[1].tobytes() for p in pictures(5, 1)]


def write_bag(path, kind, odom_child="base"):
    """1.5 s of odometry (50 Hz), commands at 0.005 + 0.1 j s for j = 0..5, two cameras at 5 Hz.

    Commands are Twist, received at those times, except in sqlite3 bags: TwistStamped with
    those stamps, received 30 ms later.
    """
    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if ros1:  # rosbags' noetic store has no tf2_msgs: register it from its message definition
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    M = ts.types

    def header(t, frame):
        sec, nanosec = divmod(int(T0) * 10**9 + int(round(t * 1e9)), 10**9)
        stamp = M["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        return M["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=stamp, frame_id=frame)

    def vec(x, y, z):
        return M["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def quat(x, y, z, w):
        return M["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))

    def transform(parent, child, pose):
        x, y, z, *q = pose.to_list()
        return M["geometry_msgs/msg/TransformStamped"](header=header(0.0, parent), child_frame_id=child,
                                                       transform=M["geometry_msgs/msg/Transform"](
                                                           translation=vec(x, y, z), rotation=quat(*q)))

    def camera_info(t, frame):
        roi = M["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        cal = {"d": np.zeros(5), "k": np.array(K), "r": np.eye(3).ravel(), "p": np.zeros(12)}
        return M["sensor_msgs/msg/CameraInfo"](header=header(t, frame), height=H, width=W, distortion_model="plumb_bob",
                                               binning_x=0, binning_y=0, roi=roi,
                                               **{(k.upper() if ros1 else k): v for k, v in cal.items()})

    events = [(0.0, "/tf_static", "tf2_msgs/msg/TFMessage", M["tf2_msgs/msg/TFMessage"](transforms=[
        transform("base", "camera_link", CAMERA_LINK), transform("camera_link", "front_optical", OPTICAL),
        transform("base", "rear_link", Pose.from_xyz_quat([-0.3, 0, 0.5], [0, 0, 1, 0])),
        transform("rear_link", "rear_optical", OPTICAL), transform("base", "imu", IMU)]))]
    for k in range(76):
        t, xyz, yaw, (vx, vy, wz) = odometry(k)
        T_odom_child = Pose.from_xyz_quat(xyz, [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)])
        if odom_child == "imu":  # publish the imu's pose and twist instead of the base's
            T_odom_child = T_odom_child @ IMU
            v_imu = np.array([vx, vy, 0.0]) + np.cross([0, 0, wz], IMU.translation)
            vx, vy = v_imu[:2]
        x, y, z, *q = T_odom_child.to_list()
        pose = M["geometry_msgs/msg/Pose"](position=M["geometry_msgs/msg/Point"](x=x, y=y, z=z), orientation=quat(*q))
        twist = M["geometry_msgs/msg/Twist"](linear=vec(vx, vy, 0), angular=vec(0, 0, wz))
        odom = M["nav_msgs/msg/Odometry"](
            header=header(t, "odom"), child_frame_id=odom_child,
            pose=M["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=M["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
        events.append((t + 0.001, "/odom", "nav_msgs/msg/Odometry", odom))
    for j in range(6):
        t = 0.005 + 0.1 * j
        cmd = M["geometry_msgs/msg/Twist"](linear=vec(1.0 + j / 10, 0.02 * j, 0), angular=vec(0, 0, 0.05 * j))
        if kind == "sqlite3":  # stamped, and received 30 ms late: the stamp is what counts
            cmd = M["geometry_msgs/msg/TwistStamped"](header=header(t, "base"), twist=cmd)
            events.append((t + 0.03, "/cmd_vel", "geometry_msgs/msg/TwistStamped", cmd))
        else:  # unstamped: the receive time is all there is
            events.append((t, "/cmd_vel", "geometry_msgs/msg/Twist", cmd))
    for j, (jpeg, rear) in enumerate(zip(jpegs(), pictures(5, 2))):
        t = 0.2 * j + 0.01
        events.append((t + 0.003, "/front/image/compressed", "sensor_msgs/msg/CompressedImage",
                       M["sensor_msgs/msg/CompressedImage"](header=header(t, "front_optical"), format="jpeg",
                                                            data=np.frombuffer(jpeg, np.uint8))))
        events.append((t + 0.003, "/rear/image_raw", "sensor_msgs/msg/Image", M["sensor_msgs/msg/Image"](
            header=header(t, "rear_wrong"), height=H, width=W, encoding="rgb8", is_bigendian=0, step=W * 3,
            data=rear.ravel())))
        events.append((t + 0.004, "/front/camera_info", "sensor_msgs/msg/CameraInfo", camera_info(t, "front_optical")))
        events.append((t + 0.004, "/rear/camera_info", "sensor_msgs/msg/CameraInfo", camera_info(t, "rear_wrong")))

    if ros1:
        writer = Writer1(path)
    else:
        storage = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=storage)
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    with writer:
        conns = {}
        for t, topic, msgtype, msg in sorted(events, key=lambda e: e[0]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], int(round((T0 + t) * 1e9)), serialize(msg, msgtype))
    return path


@pytest.fixture(scope="module", params=["ros1", "sqlite3", "mcap"])
def bag(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(request.param)
    return write_bag(folder / ("in.bag" if request.param == "ros1" else "in"), request.param)


def test_conversion_keeps_images_poses_velocities_and_extrinsics(bag, tmp_path):
    report = convert(bag, tmp_path / "rec", TOPICS)
    assert (report.states, report.commands, report.frames, report.skipped) == (76, 6, {"front": 5, "rear": 5}, 0)
    rec = Recording(tmp_path / "rec")
    assert (rec.robot.footprint_width, rec.robot.footprint_length, rec.robot.base_height) == (0.5, 0.9, 0.45)

    front, rear = rec.cameras["front"], rec.cameras["rear"]
    np.testing.assert_array_equal(front.K.ravel(), K)
    assert (front.width, front.height, rear.use_for_training, rear.weight) == (W, H, False, 2)
    np.testing.assert_allclose(front.T_base_camera.matrix, (CAMERA_LINK @ OPTICAL).matrix, atol=1e-9)
    pitch = math.radians(20)  # 2 x 10 degrees: the optical axis looks forward and down
    np.testing.assert_allclose(front.T_base_camera.rotation[:, 2], [math.cos(pitch), 0, -math.sin(pitch)], atol=1e-9)
    np.testing.assert_allclose(rear.T_base_camera.rotation[:, 2], [-1, 0, 0], atol=1e-9)  # `frame` override used
    np.testing.assert_allclose(rear.T_base_camera.translation, [-0.3, 0, 0.5], atol=1e-9)

    states = list(rec.states())
    for k in (0, 7, 75):
        t, xyz, yaw, (vx, vy, wz) = odometry(k)
        s = states[k]
        assert s.t == pytest.approx(T0 + t, abs=1e-6)
        np.testing.assert_allclose(s.T_world_base.translation, xyz, atol=1e-9)
        np.testing.assert_allclose(s.T_world_base.to_list()[3:], [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)], atol=1e-9)
        assert s.v == pytest.approx((vx, vy)) and s.extra["wz"] == pytest.approx(wz)

    frames = {c: list(rec.frames(c)) for c in rec.cameras}
    assert [f.t for f in frames["front"]] == pytest.approx([T0 + 0.2 * j + 0.01 for j in range(5)], abs=1e-6)
    for frame, picture in zip(frames["rear"], pictures(5, 2)):
        np.testing.assert_array_equal(frame.image, picture)  # raw rgb8 -> PNG is exact
    for frame, jpeg in zip(frames["front"], jpegs()):
        assert Path(frame.source).read_bytes() == jpeg  # stored as it came, not re-encoded
        decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(frame.image, decoded)


def test_a_progress_bar_counts_the_odometry_and_image_messages_only_when_asked(bag, tmp_path, capfd):
    convert(bag, tmp_path / "quiet", TOPICS)
    assert "convert" not in capfd.readouterr().err
    convert(bag, tmp_path / "bar", TOPICS, progress=True)
    err = capfd.readouterr().err
    assert "convert:   0%|" in err and "0/86" in err  # 76 odometry messages, 5 + 5 images, from the bag's index


def test_command_is_the_latest_at_or_before_each_state_until_it_times_out(bag, tmp_path):
    convert(bag, tmp_path / "rec", TOPICS)
    cmds = {round(s.t - T0, 2): (s.cmd, s.extra["cmd_wz"]) for s in Recording(tmp_path / "rec").states()}
    assert cmds[0.0] == ((0.0, 0.0), 0.0)  # before the first command
    assert cmds[0.1][0] == pytest.approx((1.0, 0.0))  # the command of 0.105 s is not yet there
    assert cmds[0.12][0] == pytest.approx((1.1, 0.02)) and cmds[0.12][1] == pytest.approx(0.05)
    assert cmds[1.0][0] == pytest.approx((1.5, 0.1))  # 0.495 s old: still held
    assert cmds[1.02] == ((0.0, 0.0), 0.0)  # 0.515 s old: timed out


def test_missing_topic_is_named_with_what_the_bag_has(bag, tmp_path):
    topics = yaml.safe_load(yaml.safe_dump(TOPICS))
    topics["cameras"]["front"]["image"] = "/front/nope"
    with pytest.raises(ConfigError) as info:
        convert(bag, tmp_path / "rec", topics)
    message = str(info.value)
    assert "cameras.front.image = '/front/nope': no such topic" in message
    assert "/odom (nav_msgs/msg/Odometry)" in message and "/rear/image_raw (sensor_msgs/msg/Image)" in message
    assert not (tmp_path / "rec").exists()


def test_wrong_message_type_and_unknown_frame(tmp_path):
    bag = write_bag(tmp_path / "in", "mcap")
    topics = yaml.safe_load(yaml.safe_dump(TOPICS))
    topics["command"] = "/odom"
    with pytest.raises(ConfigError, match=r"command = '/odom' carries nav_msgs/msg/Odometry; expected geometry_msgs"):
        convert(bag, tmp_path / "a", topics)
    topics = yaml.safe_load(yaml.safe_dump(TOPICS))
    topics["cameras"]["rear"]["frame"] = "rear_lens"
    with pytest.raises(ConfigError) as info:
        convert(bag, tmp_path / "b", topics)
    assert "cameras.rear frame 'rear_lens' is not connected to base frame 'base'" in str(info.value)
    assert "camera_link, front_optical, imu, rear_link, rear_optical" in str(info.value)


def test_extrinsics_from_the_topics_file_and_odometry_of_another_frame(tmp_path):
    bag = write_bag(tmp_path / "in", "mcap", odom_child="imu")
    topics = yaml.safe_load(yaml.safe_dump(TOPICS))
    topics["base_frame"] = "base"
    topics["cameras"]["rear"]["T_base_camera"] = [-0.4, 0.0, 0.6, 0.5, -0.5, -0.5, 0.5]
    convert(bag, tmp_path / "rec", topics)
    rec = Recording(tmp_path / "rec")
    np.testing.assert_allclose(rec.cameras["rear"].T_base_camera.to_list(), [-0.4, 0.0, 0.6, 0.5, -0.5, -0.5, 0.5])
    for s, k in zip(list(rec.states())[::25], range(0, 76, 25)):  # the imu's odometry, moved back to the base
        t, xyz, yaw, (vx, vy, wz) = odometry(k)
        np.testing.assert_allclose(s.T_world_base.translation, xyz, atol=1e-9)
        assert s.v == pytest.approx((vx, vy), abs=1e-12)


def test_cli_converts_and_reports_errors_in_one_paragraph(tmp_path):
    bag = write_bag(tmp_path / "in.bag", "ros1")
    (tmp_path / "topics.yaml").write_text(yaml.safe_dump(TOPICS))
    cli = [sys.executable, "-m", "wvn_plugins.cli", "convert"]
    done = subprocess.run([*cli, str(bag), str(tmp_path / "rec"), "--topics", str(tmp_path / "topics.yaml")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "76 states (6 commands), 5 frames of 'front', 5 frames of 'rear'" in done.stdout
    assert Recording(tmp_path / "rec").frame_count("rear") == 5
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump({**TOPICS, "odometry": "/nope"}))
    done = subprocess.run([*cli, str(bag), str(tmp_path / "rec2"), "--topics", str(tmp_path / "bad.yaml")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "odometry = '/nope': no such topic" in " ".join(done.stderr.split())  # the CLI wraps lines


def test_topics_file_is_validated(tmp_path):
    (tmp_path / "t.yaml").write_text(yaml.safe_dump({**TOPICS, "command_timeout": -1, "camras": {}}))
    with pytest.raises(ConfigError) as info:
        convert(tmp_path / "missing.bag", tmp_path / "rec", tmp_path / "t.yaml")
    assert "t.yaml" in str(info.value) and "command_timeout = -1" in str(info.value) and "camras" in str(info.value)


def test_a_path_that_is_no_bag(tmp_path):
    (tmp_path / "notes.bag").write_text("not a bag")
    for path in (tmp_path / "missing", tmp_path / "notes.bag", tmp_path):
        with pytest.raises(RecordingError, match="cannot be read as a ROS 1 .bag or ROS 2 bag folder"):
            convert(path, tmp_path / "rec", TOPICS)
