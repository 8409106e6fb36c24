"""`wvn ros1` against a real roscore: a simulated recording played by real rospy publishers in another
process (tests/support/ros1_player.py), the node in a third, this process listening and calling its
services. Skipped where ROS 1 is not installed (`make ros1` installs it; `.ci/run` does in CI)."""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.support.ros1_player import TOPICS
from tests.support.waiting import wait_for
from wvn_plugins.core import checkpoint
from wvn_plugins.core.errors import InputError
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.runtime.live.learning_process import CHECKPOINT
from wvn_plugins.runtime.ros1 import messages as m

try:
    rospy = m.import_rospy()
except m.RosMissing as exc:
    pytest.skip(f"{exc}", allow_module_level=True)
if shutil.which("roscore") is None:
    pytest.skip(f"roscore is not on PATH (ROS 1 is not installed); install it with {m.INSTALL}",
                allow_module_level=True)

from geometry_msgs.msg import Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402
from tests.support.cli import WVN

pytestmark = [pytest.mark.slow, pytest.mark.filterwarnings("ignore:notifyAll:DeprecationWarning")]  # rospy's
ROOT = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 160, 120


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


class Listener:
    """What the node publishes, as this process's rospy subscribers receive it."""

    def __init__(self):
        self.lock = threading.Lock()
        self.images: dict[str, list] = {"traversability": [], "confidence": [], "overlay": []}
        self.statuses: list[dict] = []
        self.status_times: list[float] = []  # wall clock (monotonic) each status arrived
        self.subscribers = [rospy.Subscriber(f"/wvn/front/{kind}", Image, self.images[kind].append, queue_size=100)
                            for kind in self.images]
        self.subscribers.append(rospy.Subscriber("/wvn/status", m.message_class("std_msgs/String"),
                                                 self._status))

    def _status(self, msg) -> None:
        self.status_times.append(time.monotonic())
        self.statuses.append(json.loads(msg.data))

    def stamps(self, kind: str = "traversability") -> list[tuple[int, int]]:
        return [(msg.header.stamp.secs, msg.header.stamp.nsecs) for msg in list(self.images[kind])]

    def status(self) -> dict:
        return self.statuses[-1] if self.statuses else {}

    def fresh_status(self) -> dict:
        n = len(self.statuses)
        wait_for(lambda: len(self.statuses) > n, 5, "the next status")
        return self.statuses[-1]


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    """A roscore of our own on a free port, and this process as a rospy node on it."""
    home = tmp_path_factory.mktemp("ros")
    port = free_port()
    env = {"ROS_MASTER_URI": f"http://localhost:{port}", "ROS_HOME": str(home), "ROS_LOG_DIR": str(home / "log")}
    saved = {key: os.environ.get(key) for key in env}
    os.environ.update(env)
    core = subprocess.Popen(["roscore", "-p", str(port)], stdout=open(home / "roscore.log", "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        import rosgraph

        wait_for(lambda: rosgraph.is_master_online(env["ROS_MASTER_URI"]), 60, "roscore")
        rospy.init_node("wvn_test", anonymous=True, disable_signals=True)
        rospy.set_param("/use_sim_time", True)  # the node's ROS time is the players' /clock
        yield {**os.environ, **env}
    finally:
        rospy.signal_shutdown("tests done")
        os.killpg(core.pid, signal.SIGINT)
        try:
            core.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(core.pid, signal.SIGKILL)
            core.wait()
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from wvn_plugins.data.sim import simulate

    return simulate(tmp_path_factory.mktemp("sim") / "walk", duration=8.0, size=(WIDTH, HEIGHT), heldout=0)


@pytest.fixture(scope="module")
def node(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp("node")
    (folder / "topics.yaml").write_text(TOPICS)
    log = open(folder / "node.log", "w")
    process = subprocess.Popen([WVN, "ros1", "offline", "--params", str(folder / "topics.yaml"), "--out",
                                str(folder / "out"), "--set", "runtime.overlays=0", "--set",
                                "runtime.weight_sync_period=0.5"], cwd=ROOT, env=ros, stdout=log,
                               stderr=subprocess.STDOUT)
    listener = Listener()
    yield {"process": process, "out": folder / "out", "log": folder / "node.log", "listener": listener}
    if process.poll() is None:
        process.kill()
        process.wait()


def play(ros, recording, stamps: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.support.ros1_player", str(recording), "--clock",
                             "--wait-for-status", "/wvn/status", "--stamps", str(stamps), *args], cwd=ROOT, env=ros)


def read_stamps(path: Path) -> set[tuple[int, int]]:
    if not path.exists():
        return set()
    return {tuple(map(int, line.split()[:2])) for line in path.read_text().splitlines()}  # type: ignore[misc]


def service(name: str, kind, *args):
    rospy.wait_for_service(name, timeout=10)
    return rospy.ServiceProxy(name, kind)(*args)


def check_float_image(msg) -> np.ndarray:
    assert (msg.width, msg.height, msg.encoding, msg.step) == (WIDTH, HEIGHT, "32FC1", 4 * WIDTH)
    assert msg.header.frame_id == "front_optical"
    values = np.frombuffer(msg.data, "<f4").reshape(HEIGHT, WIDTH)
    assert np.all(np.isfinite(values)) and values.min() >= 0.0 and values.max() <= 1.0
    return values


def raw(msg):
    """`msg` as the node's subscribers receive it: a rospy.AnyMsg with its publisher's type."""
    buffer = io.BytesIO()
    msg.serialize(buffer)
    any_msg = rospy.AnyMsg()
    any_msg._buff, any_msg._connection_header = buffer.getvalue(), {"type": msg._type}
    return any_msg


def test_commands_are_read_from_twist_and_twist_stamped_and_other_types_are_named():
    stamped = TwistStamped()
    stamped.header.stamp = rospy.Time(1200, 500_000_000)
    stamped.twist.linear.x, stamped.twist.linear.y, stamped.twist.angular.z = 0.5, -0.1, 0.2
    plain = Twist()
    plain.linear.x = 0.3
    expected = (m.TWIST, m.TWIST_STAMPED)
    assert m.command(*m.deserialise(raw(stamped), "/cmd_vel", expected), "/cmd_vel", 7.0) == (1200.5, (0.5, -0.1, 0.2))
    assert m.command(*m.deserialise(raw(plain), "/cmd_vel", expected), "/cmd_vel", 7.0) == (7.0, (0.3, 0.0, 0.0))
    with pytest.raises(InputError, match="/cmd_vel carries nav_msgs/Odometry; expected geometry_msgs/Twist or "):
        m.deserialise(raw(Odometry()), "/cmd_vel", expected)
    plain.angular.z = math.inf
    with pytest.raises(InputError, match=r"linear.x, linear.y, angular.z = \[0.3, 0.0, inf\]; expected finite"):
        m.command(*m.deserialise(raw(plain), "/cmd_vel", expected), "/cmd_vel", 7.0)


def test_the_node_publishes_traversability_for_the_frames_with_their_stamps_and_learns(ros, recording, node,
                                                                                        tmp_path):
    listener = node["listener"]
    player = play(ros, recording, tmp_path / "stamps.txt")
    assert player.wait(timeout=180) == 0
    sent = read_stamps(tmp_path / "stamps.txt")
    assert len(sent) == 80
    wait_for(lambda: len(listener.stamps()) >= 0.4 * len(sent), 30, "traversability images")
    time.sleep(1.0)
    got = listener.stamps()
    assert len(got) == len(set(got)) and set(got) <= sent  # each for one frame, stamped with that frame's stamp
    assert set(listener.stamps("confidence")) == set(got) and set(listener.stamps("overlay")) <= sent
    trav = check_float_image(listener.images["traversability"][-1])
    check_float_image(listener.images["confidence"][-1])
    picture = listener.images["overlay"][-1]
    assert (picture.width, picture.height, picture.encoding, len(picture.data)) == (WIDTH, HEIGHT, "rgb8",
                                                                                     3 * WIDTH * HEIGHT)
    assert trav.std() > 0.01  # a picture of something, not a constant
    status = listener.fresh_status()
    assert status["state"] == "running" and status["steps"] > 0 and status["loss"] is not None
    assert 1000.0 <= status["clock"] <= 1000.0 + 10.0  # use_sim_time: the node's ROS time is /clock
    assert status["frames_processed"] >= len(got) and status["latency_ms"] > 0
    assert not any(cause.startswith("bad_") for cause in status["skipped"]), status["skipped"]
    periods = np.diff(listener.status_times[-6:])  # ~status at 1 Hz, while the node extracts and learns
    assert len(periods) == 5 and 0.8 <= float(np.median(periods)) <= 1.3, periods
    # the services
    answer = service("/wvn/save_checkpoint", Trigger)
    assert answer.success, answer.message
    saved = Path(answer.message.split(" (")[0])
    assert saved == node["out"] / "saved" / "checkpoint_001.pt"
    state = checkpoint.load(saved, CHECKPOINT)
    assert state["steps"] > 0 and state["learner"]["trainer"] and f"({state['steps']} training steps)" in answer.message
    answer = service("/wvn/save_model", Trigger)
    assert answer.success, answer.message
    saved = Path(answer.message.split(" (")[0])
    assert saved.parent == node["out"] / "saved" and load_model(saved)[2]["steps"] > 0
    answer = service("/wvn/pause_learning", SetBool, True)
    assert answer.success and answer.message == "learning paused"
    assert listener.fresh_status()["paused"]
    answer = service("/wvn/load_model", Trigger)
    assert answer.success and str(saved) in answer.message
    status = listener.fresh_status()
    assert status["model"] == str(saved) and status["threshold"] == pytest.approx(float(load_model(saved)[1].threshold))
    rospy.set_param("/wvn/load_model_path", str(tmp_path / "missing.pt"))
    answer = service("/wvn/load_model", Trigger)
    assert not answer.success and "missing.pt" in answer.message
    rospy.delete_param("/wvn/load_model_path")
    answer = service("/wvn/pause_learning", SetBool, False)
    assert answer.success and "resumed" in answer.message
    status = listener.fresh_status()
    assert not status["paused"] and status["model"] is None
    assert node["process"].poll() is None


def test_malformed_messages_and_a_killed_publisher_are_reported_and_survived(ros, recording, node, tmp_path):
    listener, process = node["listener"], node["process"]
    if not listener.statuses:
        pytest.skip("needs the node the test before started")
    # a second robot run, JPEG-compressed this time, killed half-way
    player = play(ros, recording, tmp_path / "second.txt", "--offset", "1100", "--compressed")
    wait_for(lambda: any(s >= 1100 for s, _ in listener.stamps()), 60, "traversability of the compressed frames")
    bad_image = rospy.Publisher("/front/image", Image, queue_size=10)
    bad_odometry = rospy.Publisher("/odom", Odometry, queue_size=10)
    wait_for(lambda: bad_image.get_num_connections() and bad_odometry.get_num_connections(), 10, "connections")
    stamp = rospy.Time(1103, 50_000_000)
    wrong_encoding = Image(width=WIDTH, height=HEIGHT, encoding="16UC1", step=2 * WIDTH, data=bytes(2 * WIDTH * HEIGHT))
    wrong_size = Image(width=80, height=60, encoding="rgb8", step=240, data=bytes(240 * 60))
    nan_pose = Odometry(child_frame_id="base_link")
    nan_pose.pose.pose.position.x, nan_pose.pose.pose.orientation.w = math.nan, 1.0
    for msg in (wrong_encoding, wrong_size, nan_pose):
        msg.header.stamp = stamp
    bad_image.publish(wrong_encoding)
    bad_image.publish(wrong_size)
    bad_odometry.publish(nan_pose)
    wait_for(lambda: listener.status().get("skipped", {}).get("bad_image", 0) >= 2
             and listener.status()["skipped"].get("bad_odometry", 0) >= 1, 10, "the bad messages counted")
    log = node["log"].read_text()
    assert "/front/image: encoding = '16UC1'; expected one of rgb8, bgr8" in log
    assert "/front/image: image of 80x60; expected 160x120" in log
    assert "/odom at t = 1103.05: pose.pose: position [nan, 0.0, 0.0]" in log
    bad_image.unregister()
    bad_odometry.unregister()
    player.send_signal(signal.SIGKILL)  # the robot's drivers die
    player.wait()
    stale = wait_for(lambda: set(listener.status().get("stale", [])) >= {"/front/image", "/odom"} and listener.status(),
                     10, "the silent topics reported")
    assert stale["inputs"]["/front/image"]["publishers"] == 0 and process.poll() is None
    assert "no message on /front/image for" in node["log"].read_text()
    # they come back: a third run, commands as TwistStamped this time
    player = play(ros, recording, tmp_path / "third.txt", "--offset", "1200", "--stamped")
    wait_for(lambda: len(set(listener.stamps()) & read_stamps(tmp_path / "third.txt")) >= 10, 60,
             "traversability of the third run")
    assert not {"/front/image", "/odom"} & set(listener.fresh_status()["stale"])  # while it plays
    assert player.wait(timeout=120) == 0
    # Ctrl-C: the run stops as an interrupt and keeps what it learned
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=90) == 130, node["log"].read_text()[-3000:]
    metrics = json.loads((node["out"] / "metrics.json").read_text())
    assert metrics["skipped"]["bad_image"] >= 2 and metrics["skipped"]["bad_odometry"] >= 1
    assert "bad_command" not in metrics["skipped"]  # Twist and TwistStamped on the same topic, both taken
    assert metrics["training"]["steps"] > 0 and load_model(node["out"] / "model.pt")[2]["steps"] > 0


def test_the_shipped_launch_file_starts_the_node(ros, tmp_path):
    env = {**ros, "ROS_PACKAGE_PATH": str(ROOT / "ros"), "WVN": WVN}
    launch = subprocess.Popen(["roslaunch", "wvn_ros1", "wvn.launch", f"out:={tmp_path / 'out'}", "name:=wvn_launched"],
                              cwd=ROOT, env=env, stdout=open(tmp_path / "launch.log", "w"), stderr=subprocess.STDOUT,
                              start_new_session=True)
    try:
        statuses: list[dict] = []
        subscriber = rospy.Subscriber("/wvn_launched/status", m.message_class("std_msgs/String"),
                                      lambda msg: statuses.append(json.loads(msg.data)))
        status = wait_for(lambda: statuses and statuses[-1], 90, "the launched node's status")
        subscriber.unregister()
        assert status["state"] == "starting"  # no robot here: it waits for the camera and the odometry
        assert status["waiting_for"] == ["/front/camera_info (cameras.front.camera_info)", "/odom (odometry)"]
    finally:
        os.killpg(launch.pid, signal.SIGINT)
        launch.wait(timeout=60)
    assert "wvn: interrupted" in (tmp_path / "launch.log").read_text()
