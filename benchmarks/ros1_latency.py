"""Latency through `wvn ros1` end to end: a player's publish() of an image to another process receiving its
traversability image. Needs ROS 1 (`make ros1`); not part of `make bench` (which must run without it).

    .venv/bin/python benchmarks/ros1_latency.py [WIDTH HEIGHT SECONDS]    # default 320 240 20

Starts a roscore of its own on a free port, `wvn ros1 offline` on a simulated walk's topics and
tests/support/ros1_player.py playing it in real time with --clock under use_sim_time; prints one JSON line.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from wvn_plugins.data.sim import simulate  # noqa: E402
from tests.support.ros1_player import TOPICS  # noqa: E402
from wvn_plugins.runtime.ros1 import messages as m  # noqa: E402



def main(width: int = 320, height: int = 240, duration: float = 20.0) -> dict:
    rospy = m.import_rospy()
    import rosgraph
    from sensor_msgs.msg import Image

    work = Path(tempfile.mkdtemp(prefix="wvn_ros1_latency_"))
    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    env = {"ROS_MASTER_URI": f"http://localhost:{port}", "ROS_HOME": str(work), "ROS_LOG_DIR": str(work / "log")}
    os.environ.update(env)
    core = subprocess.Popen(["roscore", "-p", str(port)], stdout=open(work / "roscore.log", "w"),
                            stderr=subprocess.STDOUT, start_new_session=True)
    node = None
    try:
        while not rosgraph.is_master_online(env["ROS_MASTER_URI"]):
            time.sleep(0.2)
        rospy.init_node("ros1_latency", anonymous=True, disable_signals=True)
        rospy.set_param("/use_sim_time", True)
        recording = simulate(work / "walk", duration=duration, size=(width, height), heldout=0)
        (work / "topics.yaml").write_text(TOPICS)
        node = subprocess.Popen([str(Path(sys.executable).with_name("wvn")), "ros1", "offline", "--params",
                                 str(work / "topics.yaml"), "--out", str(work / "out"), "--set", "runtime.overlays=0"],
                                cwd=ROOT, env=dict(os.environ), stdout=open(work / "node.log", "w"),
                                stderr=subprocess.STDOUT)
        received: dict[tuple[int, int], float] = {}
        statuses: list[dict] = []
        rospy.Subscriber("/wvn/front/traversability", Image, queue_size=100,
                         callback=lambda msg: received.setdefault((msg.header.stamp.secs, msg.header.stamp.nsecs),
                                                                  time.time()))
        rospy.Subscriber("/wvn/status", m.message_class("std_msgs/String"),
                         lambda msg: statuses.append(json.loads(msg.data)))
        player = subprocess.run([sys.executable, "-m", "tests.support.ros1_player", str(recording), "--clock",
                                 "--wait-for-status", "/wvn/status", "--stamps", str(work / "stamps.txt")],
                                cwd=ROOT, env=dict(os.environ), timeout=duration + 300)
        player.check_returncode()
        time.sleep(3.0)  # the last frames
        sent = {}
        for line in (work / "stamps.txt").read_text().splitlines():
            secs, nsecs, wall = line.split()
            sent[(int(secs), int(nsecs))] = float(wall)
        latency = [1000 * (received[key] - wall) for key, wall in sent.items() if key in received]
        status = statuses[-1]
        return {"size": f"{width}x{height}", "frames_sent": len(sent), "published": len(latency),
                "end_to_end_ms_median": round(float(np.median(latency)), 1),
                "end_to_end_ms_p90": round(float(np.percentile(latency, 90)), 1),
                "end_to_end_ms_max": round(float(max(latency)), 1),
                "node_latency_ms": round(status["latency_ms"], 1), "steps": status["steps"],
                "skipped": status["skipped"], "load_average": os.getloadavg()[0]}
    finally:
        if node is not None:
            node.send_signal(signal.SIGINT)
            node.wait(timeout=90)
        rospy.signal_shutdown("measured")
        os.killpg(core.pid, signal.SIGINT)
        core.wait(timeout=20)


if __name__ == "__main__":
    args = sys.argv[1:]
    print(json.dumps(main(int(args[0]), int(args[1]), float(args[2])) if args else main()))
