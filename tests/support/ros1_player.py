"""A robot made of a recording: plays a recording folder (SPEC section 5) on ROS 1 topics with real rospy
publishers, as a robot's drivers would publish them.

    python -m tests.support.ros1_player RECORDING --offset 1000 [--speed 1] [--compressed] [--clock]
        [--stamped] [--wait-for-status /wvn/status] [--stamps FILE]

Topics: /front/image (sensor_msgs/Image rgb8, or CompressedImage JPEG with --compressed) and
/front/camera_info (latched, and with every frame), /tf_static (latched: base_link -> front_optical),
/odom (nav_msgs/Odometry, odom -> base_link, body-frame twist), /cmd_vel (geometry_msgs/Twist,
unstamped, or TwistStamped with --stamped) and, with --clock, /clock. Stamps are the recording's t + offset. With --wait-for-status
it publishes the latched messages and the first odometry message, then waits until the node's
status says "running" before it plays. --stamps writes each published frame's stamp
and the wall-clock time it was published at (secs nsecs time.time(), one line each, flushed).
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import cv2
import numpy as np

from wvn_plugins.data.recording import Recording
from wvn_plugins.core.types import Frame
from wvn_plugins.runtime.ros1 import messages as m

# the topics file the ROS tests and benchmarks/ros1_latency.py give `wvn ros1`, as the player publishes them
TOPICS = """\
odometry: /odom
command: /cmd_vel
robot: {footprint_width: 0.4, footprint_length: 0.8}
cameras:
  front: {image: /front/image, camera_info: /front/camera_info}
"""


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("recording")
    parser.add_argument("--offset", type=float, default=1000.0)
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--compressed", action="store_true")
    parser.add_argument("--clock", action="store_true")
    parser.add_argument("--stamped", action="store_true")
    parser.add_argument("--wait-for-status")
    parser.add_argument("--stamps")
    args = parser.parse_args()

    rospy = m.import_rospy()
    from geometry_msgs.msg import TransformStamped, Twist, TwistStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from tf2_msgs.msg import TFMessage

    rospy.init_node("robot", anonymous=True, disable_signals=True)
    rec = Recording(args.recording)
    cam = rec.cameras["front"]
    stamp = lambda t: rospy.Time.from_sec(args.offset + t)  # noqa: E731

    info = CameraInfo(width=cam.width, height=cam.height, K=list(cam.K.reshape(9)), distortion_model="plumb_bob")
    info.header.frame_id = "front_optical"
    info_pub = rospy.Publisher("/front/camera_info", CameraInfo, queue_size=10, latch=True)
    tf = TransformStamped()
    tf.header.frame_id, tf.child_frame_id = "base_link", "front_optical"
    x, y, z, qx, qy, qz, qw = cam.T_base_camera.to_list()
    tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = x, y, z
    r = tf.transform.rotation
    r.x, r.y, r.z, r.w = qx, qy, qz, qw
    tf_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
    odom_pub = rospy.Publisher("/odom", Odometry, queue_size=50, latch=True)
    cmd_pub = rospy.Publisher("/cmd_vel", TwistStamped if args.stamped else Twist, queue_size=50)
    image_pub = rospy.Publisher("/front/image", CompressedImage if args.compressed else Image, queue_size=10)
    clock_pub = rospy.Publisher("/clock", Clock, queue_size=10) if args.clock else None

    def odometry(state):
        msg = Odometry()
        msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp(state.t), "odom", "base_link"
        x, y, z, qx, qy, qz, qw = state.T_world_base.to_list()
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = x, y, z, qx, qy, qz, qw
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = state.v
        msg.twist.twist.angular.z = state.extra.get("wz", 0.0)
        return msg

    def image(frame):
        if args.compressed:
            msg = CompressedImage(format="jpeg")
            msg.data = cv2.imencode(".jpg", frame.image[..., ::-1])[1].tobytes()
        else:
            msg = Image(height=frame.image.shape[0], width=frame.image.shape[1], encoding="rgb8",
                        step=3 * frame.image.shape[1])
            msg.data = np.ascontiguousarray(frame.image).tobytes()
        msg.header.stamp, msg.header.frame_id = stamp(frame.t), "front_optical"
        return msg

    events = list(rec.events())
    t_first = events[0].t
    if clock_pub is not None:
        clock_pub.publish(Clock(clock=stamp(t_first)))
    info.header.stamp = stamp(t_first)
    info_pub.publish(info)
    tf_pub.publish(TFMessage(transforms=[tf]))
    odom_pub.publish(odometry(next(e for e in events if not isinstance(e, Frame))))
    if args.wait_for_status:
        running = threading.Event()
        rospy.Subscriber(args.wait_for_status, m.message_class("std_msgs/String"),
                         lambda msg: json.loads(msg.data).get("state") == "running" and running.set())
        running.wait()
    else:
        time.sleep(1.0)  # for the subscribers to connect
    stamps = open(args.stamps, "w") if args.stamps else None
    started = time.monotonic()
    for event in events:
        delay = started + (event.t - t_first) / args.speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if isinstance(event, Frame):
            msg = image(event)
            image_pub.publish(msg)
            info.header.stamp = msg.header.stamp
            info_pub.publish(info)
            if stamps is not None:
                stamps.write(f"{msg.header.stamp.secs} {msg.header.stamp.nsecs} {time.time()!r}\n")
                stamps.flush()
            continue
        if clock_pub is not None:
            clock_pub.publish(Clock(clock=stamp(event.t)))
        odom_pub.publish(odometry(event))
        command = TwistStamped() if args.stamped else Twist()
        twist = command.twist if args.stamped else command
        twist.linear.x, twist.linear.y = event.cmd
        twist.angular.z = event.extra.get("cmd_wz", 0.0)
        if args.stamped:
            command.header.stamp = stamp(event.t)
        cmd_pub.publish(command)
    time.sleep(0.5)  # let the last messages leave
    rospy.signal_shutdown("played")


if __name__ == "__main__":
    main()
