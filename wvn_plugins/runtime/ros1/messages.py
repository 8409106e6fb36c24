"""ROS 1 messages to the runtime's types and back: the one place that knows their fields.

Incoming messages arrive raw (`rospy.AnyMsg`) and are deserialised here by the type
their publisher announced, so a topic may carry either of the types the topics file
allows (Image or CompressedImage, Twist or TwistStamped) and a wrong type is named.
Every problem is an `InputError` naming the topic, the field, the value and what would
be right. Odometry, tf and CameraInfo are read by the functions `wvn convert` uses for
bags (`data/convert.py`), so a bag and a live robot map the same way.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ...core.errors import InputError, WvnError
from ...core.geometry import Pose
from ...core.types import CameraInfo, RobotState
from ...data.convert import TF_STATIC, CameraTopics, add_transforms, camera_from_info, odometry_state

DIST_PACKAGES = Path("/usr/lib/python3/dist-packages")  # where Debian's python3-rospy puts rospy
INSTALL = "make ros1 (apt-get install ros-core python3-rospy python3-sensor-msgs python3-nav-msgs " \
          "python3-geometry-msgs python3-tf2-msgs python3-std-srvs)"

IMAGE, COMPRESSED = "sensor_msgs/Image", "sensor_msgs/CompressedImage"
CAMERA_INFO, ODOMETRY, TF = "sensor_msgs/CameraInfo", "nav_msgs/Odometry", "tf2_msgs/TFMessage"
TWIST, TWIST_STAMPED = "geometry_msgs/Twist", "geometry_msgs/TwistStamped"
ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True), "mono8": (1, False)}


class RosMissing(WvnError):
    """rospy cannot be imported."""


def import_rospy():
    """rospy, from the venv or from Debian's dist-packages (appended, so the venv's packages win)."""
    try:
        import rospy
    except ImportError:
        if DIST_PACKAGES.is_dir() and str(DIST_PACKAGES) not in sys.path:
            sys.path.append(str(DIST_PACKAGES))
        try:
            import rospy
        except ImportError as exc:
            raise RosMissing(f"ROS 1 is not installed (import rospy: {exc}); install it with {INSTALL}") from None
    return rospy


def message_class(type_name: str):
    """The Python class of a ROS 1 message type this node reads or writes."""
    import geometry_msgs.msg
    import nav_msgs.msg
    import sensor_msgs.msg
    import std_msgs.msg
    import tf2_msgs.msg

    package, name = type_name.split("/")
    module = {"sensor_msgs": sensor_msgs.msg, "nav_msgs": nav_msgs.msg, "geometry_msgs": geometry_msgs.msg,
              "tf2_msgs": tf2_msgs.msg, "std_msgs": std_msgs.msg}[package]
    return getattr(module, name)


def deserialise(raw, topic: str, expected: tuple[str, ...]):
    """(type name, message) of a `rospy.AnyMsg`; InputError when its publisher sends another type."""
    type_name = raw._connection_header.get("type", "?")
    if type_name not in expected:
        raise InputError(f"{topic} carries {type_name}; expected {' or '.join(expected)}")
    return type_name, message_class(type_name)().deserialize(raw._buff)


def seconds(stamp) -> float:
    return stamp.secs + stamp.nsecs * 1e-9


def image_rgb(type_name: str, msg, topic: str, size: tuple[int, int]) -> np.ndarray:
    """H x W x 3 uint8 RGB of an Image or CompressedImage; `size` = (width, height) of its CameraInfo."""
    if type_name == COMPRESSED:
        bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR) if len(msg.data) else None
        if bgr is None:
            raise InputError(f"{topic}: CompressedImage of format '{msg.format}' ({len(msg.data)} bytes) cannot be "
                             "decoded; expected JPEG or PNG data")
        rgb = np.ascontiguousarray(bgr[..., ::-1])
    else:
        if msg.encoding not in ENCODINGS:
            raise InputError(f"{topic}: encoding = '{msg.encoding}'; expected one of {', '.join(ENCODINGS)}")
        channels, swap = ENCODINGS[msg.encoding]
        width, height, step = msg.width, msg.height, msg.step
        if width == 0 or height == 0 or step < width * channels or len(msg.data) < step * height:
            raise InputError(f"{topic}: {width}x{height} {msg.encoding} with step {step} and {len(msg.data)} bytes "
                             f"of data; expected step >= {width * channels} and {step * height} bytes")
        pixels = np.frombuffer(msg.data, np.uint8, count=step * height).reshape(height, step)
        rgb = pixels[:, : width * channels].reshape(height, width, channels)
        rgb = np.repeat(rgb, 3, axis=2) if channels == 1 else rgb[..., 2::-1] if swap else rgb[..., :3]
        rgb = np.ascontiguousarray(rgb)
    if (rgb.shape[1], rgb.shape[0]) != size:
        raise InputError(f"{topic}: image of {rgb.shape[1]}x{rgb.shape[0]}; expected {size[0]}x{size[1]}, the size "
                         "its CameraInfo (K) is for")
    return rgb


def command(type_name: str, msg, topic: str, now: float) -> tuple[float, tuple[float, float, float]]:
    """(time, (vx, vy, wz)) of a Twist (stamped `now`: ROS time, /clock under use_sim_time) or TwistStamped."""
    twist = msg.twist if type_name == TWIST_STAMPED else msg
    t = seconds(msg.header.stamp) if type_name == TWIST_STAMPED else now
    values = (twist.linear.x, twist.linear.y, twist.angular.z)
    if not all(math.isfinite(v) for v in values):
        raise InputError(f"{topic}: linear.x, linear.y, angular.z = {list(values)}; expected finite numbers")
    return t, values


def float_image(values: np.ndarray, header) -> Any:
    """A 32FC1 sensor_msgs/Image of an H x W array, with the frame's header (stamp and frame_id)."""
    image = message_class(IMAGE)()
    image.header, image.height, image.width = header, values.shape[0], values.shape[1]
    image.encoding, image.is_bigendian, image.step = "32FC1", 0, 4 * values.shape[1]
    image.data = np.ascontiguousarray(values, dtype="<f4").tobytes()
    return image


def rgb_image(rgb: np.ndarray, header) -> Any:
    image = message_class(IMAGE)()
    image.header, image.height, image.width = header, rgb.shape[0], rgb.shape[1]
    image.encoding, image.is_bigendian, image.step = "rgb8", 0, 3 * rgb.shape[1]
    image.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
    return image


def json_string(value: dict) -> Any:
    """A std_msgs/String holding `value` as JSON (the status topic)."""
    return message_class("std_msgs/String")(data=json.dumps(value, sort_keys=True))


def odometry(msg, topic: str, T_child_base: Pose, cmd) -> RobotState:
    """The base-frame state of a nav_msgs/Odometry, with the command (vx, vy, wz) that holds at its time."""
    t = seconds(msg.header.stamp)
    return odometry_state(msg, t, T_child_base, cmd, f"{topic} at t = {t!r}")


def transforms(msg, tf: dict[tuple[str, str], Pose]) -> None:
    """Add a /tf_static message's edges to `tf`."""
    add_transforms(tf, msg)


def camera(name: str, spec: CameraTopics, msg, tf: dict[tuple[str, str], Pose], base: str, label: str) -> CameraInfo:
    """The camera of its first sensor_msgs/CameraInfo, mounted by the topics file or /tf_static."""
    return camera_from_info(name, spec, msg, tf, base, label, spec.camera_info, f"{TF_STATIC} (so far)")
