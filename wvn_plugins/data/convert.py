"""ROS bags to recordings without ROS: `wvn convert BAG OUT --topics TOPICS.yaml` (docs/recordings.md).

`rosbags` reads ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 or MCAP storage) and
`rosbags-image` turns sensor_msgs/Image and CompressedImage into pixels. A topics file
names the streams: per camera an image and a camera_info topic, the odometry
(nav_msgs/Odometry: base pose and body-frame twist), the operator's command
(geometry_msgs/Twist or TwistStamped) and the robot's footprint. Extrinsics come from
/tf_static or from the topics file.

Two passes over the bag: the first reads the small streams (camera_info, tf_static,
commands, the first odometry message), the second streams odometry and images into a
`RecordingWriter`, one states.csv row per odometry message with the command held from
the latest command at or before it (zero once older than `command_timeout`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..core.errors import ConfigError, InputError, RecordingError
from ..core.geometry import Pose, check_intrinsics
from .recording import RecordingWriter
from ..core.types import CameraInfo, RobotInfo, RobotState

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)
COMMAND_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
TF_STATIC = "/tf_static"
MAX_SKIP_NOTES = 20  # skipped messages described one by one in the report; the rest are counted


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


class CameraTopics(_Strict):
    image: str = Field(description="sensor_msgs/Image or CompressedImage topic")
    camera_info: str = Field(description="sensor_msgs/CameraInfo topic: K and image size")
    frame: str | None = Field(None, description="optical frame for the tf lookup; default: camera_info's frame_id")
    T_base_camera: list[float] | None = Field(
        None, min_length=7, max_length=7, description="[x, y, z, qx, qy, qz, qw] of the optical frame in the base "
        "frame; given, no tf lookup")
    use_for_training: bool = True
    weight: int = Field(1, ge=1, description="camera scheduler weight")


class RobotSpec(_Strict):
    footprint_width: float = Field(gt=0, description="metres")
    footprint_length: float = Field(gt=0, description="metres")
    base_height: float = Field(0.0, description="metres of the base frame above the ground")


class Topics(_Strict):
    """The topics file of `wvn convert`."""

    odometry: str = Field(description="nav_msgs/Odometry topic: base pose and body-frame twist")
    command: str = Field(description="geometry_msgs/Twist or TwistStamped topic: the operator's command")
    base_frame: str | None = Field(None, description="the robot's base frame; default: the odometry's child_frame_id")
    command_timeout: float = Field(0.5, gt=0, description="seconds after which a command no longer holds (then 0)")
    robot: RobotSpec
    cameras: dict[str, CameraTopics] = Field(min_length=1)


@dataclass
class ConversionReport:
    """What a conversion wrote and what it had to leave out."""

    out: Path
    states: int = 0
    commands: int = 0
    frames: dict[str, int] = field(default_factory=dict)
    skipped: int = 0
    notes: list[str] = field(default_factory=list)  # why messages were skipped, the first MAX_SKIP_NOTES

    def skip(self, note: str) -> None:
        self.skipped += 1
        if len(self.notes) < MAX_SKIP_NOTES:
            self.notes.append(note)

    def summary(self) -> str:
        frames = ", ".join(f"{n} frames of '{c}'" for c, n in self.frames.items())
        text = f"{self.out}: {self.states} states ({self.commands} commands), {frames}"
        if self.skipped:
            text += f"; skipped {self.skipped} messages:\n  " + "\n  ".join(self.notes)
        return text


def load_topics(source: str | Path | dict) -> tuple[Topics, str]:
    """Validate a topics file (or dict); every problem names its key and value."""
    label = "topics" if isinstance(source, dict) else str(source)
    if isinstance(source, dict):
        raw = source
    else:
        try:
            raw = yaml.safe_load(Path(source).read_text())
        except OSError as exc:
            raise ConfigError(f"topics file '{source}' cannot be read: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"topics file '{source}' is not valid YAML: {exc}") from None
    try:
        return Topics.model_validate(raw), label
    except ValidationError as exc:
        problems = [
            f"{'.'.join(map(str, e['loc'])) or 'the top level'} = {e.get('input')!r}: {e['msg']}" for e in exc.errors()
        ]
        raise ConfigError(f"{label}: " + "; ".join(problems)) from None


def convert(bag: str | Path, out: str | Path, topics: str | Path | dict, progress: bool = False) -> ConversionReport:
    """Convert one ROS 1 ``.bag`` file or ROS 2 bag folder into a recording folder `out`. `progress`: a bar
    over the odometry and image messages (the second pass; the first reads only the small streams)."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    spec, label = load_topics(topics)
    bag = _bag_path(Path(bag))
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, OSError, ValueError) as exc:
        raise RecordingError(f"{bag} cannot be read as a ROS 1 .bag or ROS 2 bag folder: {exc}") from None
    report = ConversionReport(out=Path(out))
    try:
        conns = _connections(reader, spec, label, bag)
        first = _first_pass(reader, conns, spec, report)
        if not first.odometry_child:
            raise ConfigError(f"{label}: odometry = '{spec.odometry}' has no readable messages in {bag}")
        base = spec.base_frame or first.odometry_child
        where = f"{TF_STATIC} in {bag}"
        T_child_base = tf_chain(first.tf, first.odometry_child, base, "odometry child_frame_id", label, where)
        cameras = []
        for name, cam in spec.cameras.items():
            info = first.camera_info.get(cam.camera_info)
            if info is None:
                raise ConfigError(f"{label}: cameras.{name}.camera_info = '{cam.camera_info}' has no messages in {bag}")
            cameras.append(camera_from_info(name, cam, info, first.tf, base, label, f"{bag}: {cam.camera_info}", where))
        robot = RobotInfo(spec.robot.footprint_width, spec.robot.footprint_length, spec.robot.base_height)
        report.commands, report.frames = len(first.command_t), {c.name: 0 for c in cameras}
        if not report.commands:
            report.notes.append(f"{spec.command}: no messages, so the command is 0 throughout")
        with RecordingWriter(out, robot=robot, cameras=cameras, extra_columns=("wz", "cmd_wz")) as writer:
            _second_pass(reader, conns, spec, first, T_child_base, writer, report, progress)
    finally:
        reader.close()
    return report


def _bag_path(path: Path) -> Path:
    """A ROS 2 bag is its folder; accept the .db3 / .mcap file inside it too."""
    if path.is_file() and path.suffix != ".bag" and (path.parent / "metadata.yaml").is_file():
        return path.parent
    return path


def _connections(reader, spec: Topics, label: str, bag: Path) -> dict[str, list]:
    """Connections per topic, after checking that each named topic exists with a usable type."""
    wanted: dict[tuple[str, ...], tuple[str, tuple[str, ...]]] = {
        ("odometry",): (spec.odometry, ODOMETRY_TYPES), ("command",): (spec.command, COMMAND_TYPES)}
    for name, cam in spec.cameras.items():
        wanted[("cameras", name, "image")] = (cam.image, IMAGE_TYPES)
        wanted[("cameras", name, "camera_info")] = (cam.camera_info, CAMERA_INFO_TYPES)
    present = {c.topic: c.msgtype for c in reader.connections}
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "no topics"
    for key, (topic, types) in wanted.items():
        if topic not in present:
            raise ConfigError(f"{label}: {'.'.join(key)} = '{topic}': no such topic in {bag}; it has: {listing}")
        if present[topic] not in types:
            raise ConfigError(
                f"{label}: {'.'.join(key)} = '{topic}' carries {present[topic]}; expected {' or '.join(types)}"
            )
    conns: dict[str, list] = {}
    for c in reader.connections:
        conns.setdefault(c.topic, []).append(c)
    return conns


@dataclass
class _FirstPass:
    tf: dict[tuple[str, str], Pose] = field(default_factory=dict)  # (parent, child) -> T_parent_child
    camera_info: dict[str, Any] = field(default_factory=dict)  # topic -> first CameraInfo message
    command_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    command: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # vx, vy, wz
    odometry_child: str = ""


def _messages(reader, conns, topics, report: ConversionReport):
    """(connection, receive time ns, message) of these topics in bag order; unreadable ones skipped."""
    from rosbags.highlevel import AnyReaderError

    for conn, stamp, raw in reader.messages(connections=[c for t in topics for c in conns[t]]):
        try:
            yield conn, stamp, reader.deserialize(raw, conn.msgtype)
        except AnyReaderError as exc:
            report.skip(f"{conn.topic} received at {stamp * 1e-9!r}: cannot deserialise ({exc})")


def _first_pass(reader, conns, spec: Topics, report: ConversionReport) -> _FirstPass:
    """The small streams: first camera_info and odometry messages, all of /tf_static and the commands."""
    first = _FirstPass()
    for topic in {cam.camera_info for cam in spec.cameras.values()}:  # of these, the first message is enough
        first.camera_info[topic] = next((msg for _, _, msg in _messages(reader, conns, [topic], report)), None)
    odometry = next((msg for _, _, msg in _messages(reader, conns, [spec.odometry], report)), None)
    first.odometry_child = odometry.child_frame_id.strip("/") if odometry is not None else ""
    commands = []
    for conn, stamp, msg in _messages(reader, conns, [spec.command] + [TF_STATIC] * (TF_STATIC in conns), report):
        if conn.topic == TF_STATIC:
            try:
                add_transforms(first.tf, msg)
            except InputError as exc:
                raise RecordingError(str(exc)) from None
        else:
            twist = msg.twist if hasattr(msg, "twist") else msg
            t = _stamp(msg.header.stamp) if hasattr(msg, "header") else stamp * 1e-9  # unstamped: receive time
            commands.append((t, twist.linear.x, twist.linear.y, twist.angular.z))
    if commands:
        array = np.array(sorted(commands))
        first.command_t, first.command = array[:, 0], array[:, 1:]
    return first


def _second_pass(reader, conns, spec: Topics, first: _FirstPass, T_child_base: Pose, writer: RecordingWriter,
                 report: ConversionReport, progress: bool = False) -> None:
    from rosbags.image import message_to_cvimage
    from tqdm import tqdm

    cameras = {cam.image: name for name, cam in spec.cameras.items()}
    last = {spec.odometry: -math.inf, **{topic: -math.inf for topic in cameras}}
    total = sum(c.msgcount for topic in last for c in conns[topic])  # from the bag's index, nothing read
    for conn, _, msg in tqdm(_messages(reader, conns, list(last), report), total=total, desc="convert", unit="msg",
                             disable=not progress, leave=False):
        t = _stamp(msg.header.stamp)
        if t <= last[conn.topic]:
            report.skip(f"{conn.topic} at t = {t!r}: not after the previous message's t = {last[conn.topic]!r}")
            continue
        last[conn.topic] = t
        if conn.topic == spec.odometry:
            i = int(np.searchsorted(first.command_t, t, side="right")) - 1
            cmd = first.command[i] if i >= 0 and t - first.command_t[i] <= spec.command_timeout else np.zeros(3)
            try:
                state = odometry_state(msg, t, T_child_base, cmd, f"{conn.topic} at t = {t!r}")
            except InputError as exc:  # e.g. a zero quaternion in one message
                report.skip(f"{conn.topic} at t = {t!r}: {exc}")
                continue
            writer.add_state(state)
            report.states += 1
            continue
        camera = cameras[conn.topic]
        head = bytes(msg.data[:8])
        image: bytes | np.ndarray
        if hasattr(msg, "format") and (head[:3] == b"\xff\xd8\xff" or head == b"\x89PNG\r\n\x1a\n"):
            image = bytes(msg.data)  # already a JPEG or PNG: stored as is, without re-encoding
        else:
            try:
                image = np.ascontiguousarray(message_to_cvimage(msg, "rgb8"))
            except Exception as exc:  # rosbags-image / OpenCV on a broken or unsupported message
                report.skip(f"{conn.topic} at t = {t!r}: cannot decode ({type(exc).__name__}: {exc})")
                continue
        writer.add_frame(camera, t, image)
        report.frames[camera] += 1


# --- shared with the live ROS node (wvn_plugins/runtime/ros1): duck-typed over ROS 1 and ROS 2 messages ---


def add_transforms(tf: dict[tuple[str, str], Pose], message) -> None:
    """Add a tf2_msgs/TFMessage's transforms to `tf`: (parent, child) -> T_parent_child."""
    for tr in message.transforms:
        q, p = tr.transform.rotation, tr.transform.translation
        edge = (tr.header.frame_id.strip("/"), tr.child_frame_id.strip("/"))
        tf[edge] = Pose.from_xyz_quat((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), what=f"{TF_STATIC} {edge[0]} -> {edge[1]}")


def odometry_state(msg, t: float, T_child_base: Pose, cmd, what: str) -> RobotState:
    """A nav_msgs/Odometry's pose and twist moved from its child frame to the base frame, with the command
    (vx, vy, wz) that holds at its time. InputError, naming `what`, when a number is not finite."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    T_world_child = Pose.from_xyz_quat((p.x, p.y, p.z), (q.x, q.y, q.z, q.w), what=f"{what}: pose.pose")
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    v_child, w = np.array([lin.x, lin.y, lin.z], dtype=float), np.array([ang.x, ang.y, ang.z], dtype=float)
    if not (np.all(np.isfinite(v_child)) and np.all(np.isfinite(w))):
        raise InputError(f"{what}: twist.twist linear {v_child.tolist()} / angular {w.tolist()} is not finite; "
                         "expected finite numbers (m/s, rad/s)")
    T_base_child = T_child_base.inverse()
    # rigid body: the base origin moves with v_child + w x r, r = base origin in the child frame
    v = T_base_child.rotation @ (v_child + np.cross(w, T_child_base.translation))
    w_base = T_base_child.rotation @ w
    return RobotState(t=t, T_world_base=T_world_child @ T_child_base, v=(float(v[0]), float(v[1])),
                      cmd=(float(cmd[0]), float(cmd[1])), extra={"wz": float(w_base[2]), "cmd_wz": float(cmd[2])})


def camera_from_info(name: str, cam: CameraTopics, info, tf: dict[tuple[str, str], Pose], base: str, label: str,
                     where: str, tf_where: str) -> CameraInfo:
    """The camera of a sensor_msgs/CameraInfo (`where` names it in errors), mounted by the topics file's
    T_base_camera or by the `tf` edges (`tf_where` says where they came from)."""
    K = np.asarray(info.k if hasattr(info, "k") else info.K, dtype=np.float64)  # ROS 2 k, ROS 1 K
    where = f"{where} (cameras.{name}.camera_info)"
    try:
        K = check_intrinsics(K, what=f"{where} K")
    except InputError as exc:
        raise RecordingError(f"{exc}; the camera is not calibrated?") from None
    if info.width <= 0 or info.height <= 0:
        raise RecordingError(f"{where}: image size {info.width}x{info.height}; expected both sides > 0")
    if cam.T_base_camera is not None:
        try:
            T = Pose.from_list(cam.T_base_camera, what=f"{label}: cameras.{name}.T_base_camera")
        except InputError as exc:
            raise ConfigError(str(exc)) from None
    else:
        frame = cam.frame or info.header.frame_id.strip("/")
        T = tf_chain(tf, base, frame, f"cameras.{name} frame", label, tf_where)
    return CameraInfo(name=name, width=int(info.width), height=int(info.height), K=K, T_base_camera=T,
                      use_for_training=cam.use_for_training, weight=cam.weight)


def tf_chain(tf: dict[tuple[str, str], Pose], source: str, target: str, what: str, label: str, where: str) -> Pose:
    """T_source_target composed along the `tf` edges (from `where`), walked in either direction."""
    reached, todo = {source: Pose.identity()}, deque([source])
    while todo:
        frame = todo.popleft()
        for (parent, child), T in tf.items():
            for a, b, step in ((parent, child, T), (child, parent, None)):
                if a == frame and b not in reached:
                    reached[b] = reached[frame] @ (step if step is not None else T.inverse())
                    todo.append(b)
    if target not in reached:
        frames = sorted({f for edge in tf for f in edge}) or ["none"]
        raise ConfigError(
            f"{label}: {what} '{target}' is not connected to base frame '{source}' by {where} "
            f"(frames there: {', '.join(frames)}); give T_base_camera in the topics file or name another frame"
        )
    return reached[target]


def _stamp(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9
