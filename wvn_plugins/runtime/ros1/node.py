"""The ROS 1 node: a robot's topics into the live runtime, its predictions back out (docs/ros.md).

Started by `wvn ros1 CONFIG --params TOPICS.yaml --out OUT` (the topics file of `wvn
convert`). It subscribes to what the topics file names, waits until every camera's first
CameraInfo, the first odometry message and the /tf_static edges it needs have come, then
starts the live runtime's two processes on a `QueueSource` that its callbacks feed, and
publishes per processed frame ``~<camera>/traversability`` and ``~<camera>/confidence``
(32FC1) and ``~<camera>/overlay`` (rgb8) with the frame's header, and ``~status`` (JSON in a
std_msgs/String) once a second. Services: ``~save_model``, ``~save_checkpoint`` (the
learner's whole state) and ``~load_model`` (std_srvs/Trigger; load reads the file named by
the ``~load_model_path`` parameter, by default the last model saved) and
``~pause_learning`` (std_srvs/SetBool).

Time is the messages' stamps; an unstamped Twist is stamped with ROS time, which is /clock
under ``use_sim_time``. A message the node cannot use is counted by cause (``skipped`` in the
status and in metrics.json), logged (the first few of each cause, then every 100th) and
dropped; the run goes on. A data topic silent for `stale_after` seconds is reported once and
listed in the status until it speaks again.
"""

from __future__ import annotations

import dataclasses
import statistics
import threading
import time
from collections import Counter, OrderedDict, deque
from pathlib import Path
from typing import Any, Callable

from ...config import Config
from ...core.errors import ConfigError, InputError, WvnError
from ...core.geometry import Pose
from ...core.types import FrameEvent, RobotInfo
from ...data.convert import load_topics, tf_chain
from ...data.sources import QueueSource
from ...report.plots import overlay
from ..live import LiveError, LiveRun
from . import messages as m

NAME = "wvn"
STATUS_PERIOD = 1.0  # s, wall clock
STALE_AFTER = 2.0  # s without a message on a data topic before it is reported
SETUP_TIMEOUT = 60.0  # s to wait for CameraInfo, odometry and /tf_static
WARN_FIRST = 3  # messages of one cause logged one by one; then every 100th
HEADERS = 64  # headers kept for frames not published yet (superseded frames are never published)


class RosSource(QueueSource):
    """A QueueSource that also counts the messages the node could not turn into frames or states."""

    def reject(self, cause: str) -> int:
        with self._ready:
            self.skipped[cause] += 1
            return self.skipped[cause]


@dataclasses.dataclass
class Input:
    topic: str
    kind: str  # image, camera_info, odometry, command, tf
    watched: bool  # reported when silent for stale_after s
    subscriber: Any = None
    messages: int = 0
    last: float = 0.0  # wall clock of the last message
    stale: bool = False


class Ros1Node:
    """One run of the node; `run()` returns the live run's metrics (docs/live.md)."""

    def __init__(self, config: Config, topics: str | Path | dict, out: str | Path, *, duration: float | None = None,
                 learner_threads: int = 1, argv: list[str] | tuple[str, ...] = (),
                 setup_timeout: float = SETUP_TIMEOUT, stale_after: float = STALE_AFTER):
        self.spec, self.label = load_topics(topics)
        self.config, self.out, self.duration, self.learner_threads = config, Path(out), duration, learner_threads
        self.argv, self.setup_timeout, self.stale_after = list(argv), setup_timeout, stale_after
        self.rospy: Any = None
        self.live: LiveRun | None = None
        self.source: RosSource | None = None
        self.early: Counter[str] = Counter()  # messages before the source existed, by cause
        self.infos: dict[str, Any] = {}  # camera -> its first CameraInfo
        self.tf: dict[tuple[str, str], Pose] = {}
        self.odometry_child: str | None = None
        self.T_child_base: Pose | None = None
        self.commands: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=500)
        self.last_t: dict[str, float] = {}  # topic -> stamp of its last message taken
        self.headers: OrderedDict[tuple[str, float], tuple[Any, float]] = OrderedDict()  # (camera, t) -> header, wall
        self.latency_ms: deque[float] = deque(maxlen=100)  # image received -> traversability published
        self.inputs: dict[str, Input] = {}
        self.publishers: dict[str, dict[str, Any]] = {}
        self.status_publisher: Any = None
        self.saved: list[Path] = []  # models ~save_model wrote (~load_model's default is the last)
        self.checkpoints = 0  # learner states ~save_checkpoint wrote
        self.lock = threading.Lock()
        self.stopping = threading.Event()

    # --- running -------------------------------------------------------------------------------

    def run(self) -> dict:
        rospy = self.rospy = m.import_rospy()
        rospy.init_node(NAME, argv=[NAME, *self.argv], disable_signals=True)  # the live run handles SIGINT/SIGTERM
        status = threading.Thread(target=self._status_loop, name="wvn-ros1-status", daemon=True)
        try:
            self._subscribe()
            self.status_publisher = rospy.Publisher("~status", m.message_class("std_msgs/String"), queue_size=2)
            status.start()
            self.source = self._setup()
            self.live = LiveRun(self.config, self.source, self.out, on_prediction=self._publish,
                                duration=self.duration, learner_threads=self.learner_threads)
            self._advertise()
            self.live.start()
            rospy.on_shutdown(self.source.close)  # `rosnode kill`: the run ends as at the end of a source
            rospy.loginfo(f"wvn: learning process pid {self.live.learner_pid}; cameras "
                          f"{', '.join(self.source.cameras)}; writing to {self.out}")
            return self.live.run()
        finally:
            self.stopping.set()
            if self.source is not None:
                self.source.close()
            rospy.signal_shutdown("the live run ended")
            status.join(timeout=5.0)

    def _subscribe(self) -> None:
        spec = self.spec
        wanted = [(spec.odometry, "odometry", True), (spec.command, "command", False), (m.TF_STATIC, "tf", False)]
        for cam in spec.cameras.values():
            wanted += [(cam.image, "image", True), (cam.camera_info, "camera_info", False)]
        for topic, kind, watched in wanted:
            if topic not in self.inputs:
                self.inputs[topic] = Input(topic, kind, watched)
                self.inputs[topic].subscriber = self.rospy.Subscriber(topic, self.rospy.AnyMsg, self._receive,
                                                                      callback_args=topic, queue_size=10)

    def _setup(self) -> RosSource:
        """Wait until the cameras, the odometry frame and the extrinsics are known; the source to feed."""
        deadline, next_note = time.monotonic() + self.setup_timeout, time.monotonic() + 5.0
        while True:
            waiting, problem = self._waiting_for(), None
            if not waiting:
                try:
                    return self._source()
                except ConfigError as exc:  # /tf_static may still be incomplete
                    problem = str(exc)
            if self.rospy.is_shutdown():
                raise WvnError("the node was shut down before its setup completed")
            now = time.monotonic()
            what = problem or "messages on " + ", ".join(waiting)
            if now > deadline:
                raise ConfigError(f"{self.label}: after {self.setup_timeout:g} s still waiting for {what}; check "
                                  "them with `rostopic list` and `rostopic hz`")
            if now > next_note:
                self.rospy.loginfo(f"wvn: waiting for {what}")
                next_note = now + 5.0
            time.sleep(0.05)

    def _waiting_for(self) -> list[str]:
        missing = [f"{cam.camera_info} (cameras.{name}.camera_info)" for name, cam in self.spec.cameras.items()
                   if name not in self.infos]
        return missing + ([f"{self.spec.odometry} (odometry)"] if self.odometry_child is None else [])

    def _source(self) -> RosSource:
        spec = self.spec
        assert self.odometry_child is not None
        base = spec.base_frame or self.odometry_child
        with self.lock:
            tf = dict(self.tf)
        T_child_base = tf_chain(tf, self.odometry_child, base, "odometry child_frame_id", self.label,
                                f"{m.TF_STATIC} (so far)")
        cameras = [m.camera(name, cam, self.infos[name], tf, base, self.label) for name, cam in spec.cameras.items()]
        robot = RobotInfo(spec.robot.footprint_width, spec.robot.footprint_length, spec.robot.base_height)
        source = RosSource(robot, cameras, name=f"ros1 {self.rospy.get_name()}")
        for cause, n in self.early.items():
            source.skipped[cause] += n
        self.T_child_base = T_child_base
        return source

    def _advertise(self) -> None:
        rospy = self.rospy
        assert self.source is not None
        image = m.message_class(m.IMAGE)
        for camera in self.source.cameras:
            self.publishers[camera] = {kind: rospy.Publisher(f"~{camera}/{kind}", image, queue_size=5)
                                       for kind in ("traversability", "confidence", "overlay")}
        from std_srvs.srv import SetBool, SetBoolResponse, Trigger, TriggerResponse

        rospy.Service("~save_model", Trigger, lambda req: TriggerResponse(*self._answer(self._save)))
        rospy.Service("~save_checkpoint", Trigger,
                      lambda req: TriggerResponse(*self._answer(lambda: self._save(checkpoint=True))))
        rospy.Service("~load_model", Trigger, lambda req: TriggerResponse(*self._answer(self._load)))
        rospy.Service("~pause_learning", SetBool,
                      lambda req: SetBoolResponse(*self._answer(lambda: self._pause(req.data))))

    # --- incoming ------------------------------------------------------------------------------

    def _receive(self, raw, topic: str) -> None:
        """Every subscription's callback (rospy's threads): a message the node cannot use is counted and dropped."""
        put = self.inputs[topic]
        put.messages += 1
        put.last = time.monotonic()
        if put.stale:
            put.stale = False
            self.rospy.loginfo(f"wvn: {topic} is publishing again")
        try:
            getattr(self, f"_on_{put.kind}")(topic, raw)
        except InputError as exc:
            self._reject(f"bad_{put.kind}", str(exc))
        except Exception as exc:  # a message no check foresaw must not end a long run
            self._reject(f"bad_{put.kind}", f"{topic}: {type(exc).__name__}: {exc}")

    def _reject(self, cause: str, message: str) -> None:
        if self.source is not None:
            n = self.source.reject(cause)
        else:
            self.early[cause] += 1
            n = self.early[cause]
        if n <= WARN_FIRST or n % 100 == 0:
            self.rospy.logwarn(f"wvn: skipped ({cause}, {n} so far): {message}")

    def _in_order(self, topic: str, t: float, kind: str) -> bool:
        last = self.last_t.get(topic)
        if last is not None and t <= last:
            self._reject(f"{kind}_out_of_order", f"{topic} at t = {t!r}: not after the previous message's t = {last!r}")
            return False
        self.last_t[topic] = t
        return True

    def _on_camera_info(self, topic: str, raw) -> None:
        _, info = m.deserialise(raw, topic, (m.CAMERA_INFO,))
        for name, cam in self.spec.cameras.items():
            if cam.camera_info == topic:
                self.infos.setdefault(name, info)

    def _on_tf(self, topic: str, raw) -> None:
        _, msg = m.deserialise(raw, topic, (m.TF,))
        with self.lock:
            m.transforms(msg, self.tf)

    def _on_command(self, topic: str, raw) -> None:
        type_name, msg = m.deserialise(raw, topic, (m.TWIST, m.TWIST_STAMPED))
        self.commands.append(m.command(type_name, msg, topic, self.rospy.get_time()))

    def _command_at(self, t: float) -> tuple[float, float, float]:
        """The latest command at or before t; zero once older than command_timeout."""
        for t_cmd, cmd in reversed(self.commands):
            if t_cmd <= t:
                return cmd if t - t_cmd <= self.spec.command_timeout else (0.0, 0.0, 0.0)
        return (0.0, 0.0, 0.0)

    def _on_odometry(self, topic: str, raw) -> None:
        _, msg = m.deserialise(raw, topic, (m.ODOMETRY,))
        if self.source is None or self.T_child_base is None:
            self.odometry_child = self.odometry_child or msg.child_frame_id.strip("/")
            self.early["before_start"] += 1
            return
        t = m.seconds(msg.header.stamp)
        state = m.odometry(msg, topic, self.T_child_base, self._command_at(t))
        if self._in_order(topic, t, "odometry"):
            self.source.put_state(state)

    def _on_image(self, topic: str, raw) -> None:
        type_name, msg = m.deserialise(raw, topic, (m.IMAGE, m.COMPRESSED))
        if self.source is None:
            self.early["before_start"] += 1
            return
        for name, cam in self.spec.cameras.items():
            if cam.image != topic:
                continue
            info = self.source.cameras[name]
            rgb = m.image_rgb(type_name, msg, topic, (info.width, info.height))
            t = m.seconds(msg.header.stamp)
            if not self._in_order(f"{topic} {name}", t, "image"):
                return
            with self.lock:
                self.headers[(name, t)] = (msg.header, time.monotonic())
                while len(self.headers) > HEADERS:
                    self.headers.popitem(last=False)
            self.source.put_frame(name, t, rgb, source=f"{topic} at t = {t!r}")

    # --- outgoing ------------------------------------------------------------------------------

    def _publish(self, event: FrameEvent) -> None:
        """The live run's on_prediction (its own thread): the frame's traversability, confidence and overlay."""
        frame, prediction = event.frame, event.prediction
        with self.lock:
            header, received = self.headers.pop((frame.camera, frame.t), (None, None))
        if prediction is None or header is None:
            return
        out = self.publishers[frame.camera]
        out["traversability"].publish(m.float_image(prediction.traversability, header))
        out["confidence"].publish(m.float_image(prediction.confidence, header))
        if out["overlay"].get_num_connections():
            assert self.live is not None
            picture = overlay(frame.image, prediction.traversability, float(self.live.model.threshold))
            out["overlay"].publish(m.rgb_image(picture, header))
        if received is not None:
            self.latency_ms.append((time.monotonic() - received) * 1000)

    def _status_loop(self) -> None:
        while not self.stopping.wait(STATUS_PERIOD):
            try:
                self.status_publisher.publish(m.json_string(self.status()))
            except Exception as exc:  # the status must not end the run
                self.rospy.logwarn(f"wvn: status: {type(exc).__name__}: {exc}")

    def status(self) -> dict:
        """What ~status publishes: the live run's `LiveStatus` and the node's inputs."""
        now, live = time.monotonic(), self.live
        running = live is not None and live.running
        inputs, stale = {}, []
        for put in self.inputs.values():
            age = now - put.last if put.messages else None
            if running and put.watched and age is not None and age > self.stale_after:
                stale.append(put.topic)
                if not put.stale:
                    put.stale = True
                    self.rospy.logwarn(f"wvn: no message on {put.topic} for {age:.1f} s "
                                       f"({put.subscriber.get_num_connections()} publishers); the run goes on and "
                                       "takes its messages again when they come")
            inputs[put.topic] = {"messages": put.messages, "age_s": age,
                                 "publishers": put.subscriber.get_num_connections()}
        status: dict[str, Any] = {"state": "starting", "inputs": inputs, "stale": stale,
                                  "clock": self.rospy.get_time(), "waiting_for": self._waiting_for(),
                                  "latency_ms": statistics.median(self.latency_ms) if self.latency_ms else None}
        if live is not None and running:
            try:
                status.update(dataclasses.asdict(live.status(timeout=2.0)), state="running")
            except LiveError:
                pass
        if self.stopping.is_set():
            status["state"] = "stopped"
        return status

    # --- services --------------------------------------------------------------------------------

    def _answer(self, action: Callable[[], str]) -> tuple[bool, str]:
        try:
            return True, action()
        except WvnError as exc:
            self.rospy.logwarn(f"wvn: {exc}")
            return False, str(exc)

    def _save(self, checkpoint: bool = False) -> str:
        assert self.live is not None
        if checkpoint:
            self.checkpoints += 1
            path = self.out / "saved" / f"checkpoint_{self.checkpoints:03d}.pt"
        else:
            path = self.out / "saved" / f"model_{len(self.saved) + 1:03d}.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        if checkpoint:
            steps = self.live.save_checkpoint(path)
        else:
            steps = self.live.save_model(path)
            self.saved.append(path)
        return f"{path} ({steps} training steps)"

    def _load(self) -> str:
        assert self.live is not None
        path = self.rospy.get_param("~load_model_path", "") or (str(self.saved[-1]) if self.saved else "")
        if not path:
            raise InputError("~load_model_path is not set and no model was saved yet; set it to a model.pt "
                             "(rosparam set ~load_model_path FILE) or call ~save_model first")
        self.live.load_model(path)
        return f"inferring with {path}; learning paused until ~pause_learning false"

    def _pause(self, paused: bool) -> str:
        assert self.live is not None
        self.live.pause_learning(paused)
        return "learning paused" if paused else "learning resumed (with the learner's own weights)"

