"""The recording format of docs/recordings.md, shared by the reader and the writer: its names and the
checks of recording.yaml.

`parse_recording_yaml` is what both sides hold recording.yaml to: the reader to what it
opens, the writer to what it is about to write (it never writes what the reader refuses).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable

import numpy as np

from ...core.errors import InputError, RecordingError
from ...core.geometry import Pose, check_intrinsics
from ...core.types import CameraInfo, RobotInfo

VERSION = 1
STATE_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "cmd_vx", "cmd_vy")
VELOCITY_COLUMNS = {"vx", "vy", "cmd_vx", "cmd_vy"}
INDEX_COLUMNS = ("t", "file")
IMAGE_SUFFIXES = {"PNG": ".png", "JPEG": ".jpg"}
LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, LABEL_IGNORE = 255, 0, 127
ROBOT_KEYS = {"footprint_width", "footprint_length", "base_height"}
CAMERA_KEYS = {"width", "height", "K", "T_base_camera", "use_for_training", "weight"}


def parse_recording_yaml(meta: dict, path: Path) -> tuple[RobotInfo, dict[str, CameraInfo]]:
    """The robot and the cameras of a recording.yaml's content; `path` names the file in messages."""
    version = meta.get("version")
    if version != VERSION or isinstance(version, bool):
        raise RecordingError(f"{path}: version = {version!r}; expected {VERSION}")
    unknown = set(meta) - {"version", "robot", "cameras"}
    if unknown:
        raise RecordingError(
            f"{path}: unknown key(s) {sorted(unknown, key=repr)}; valid keys: version, robot, cameras")
    robot = _robot(meta.get("robot"), path)
    cameras = meta.get("cameras")
    if not isinstance(cameras, dict) or not cameras:
        raise RecordingError(f"{path}: cameras = {cameras!r}; expected a mapping of camera names to cameras")
    return robot, {str(name): _camera(str(name), spec, path) for name, spec in cameras.items()}


def recording_yaml(robot: RobotInfo, cameras: Iterable[CameraInfo]) -> dict:
    """The content of recording.yaml for this robot and these cameras."""
    return {
        "version": VERSION,
        "robot": {"footprint_width": float(robot.footprint_width), "footprint_length": float(robot.footprint_length),
                  "base_height": float(robot.base_height)},
        "cameras": {camera.name: _camera_yaml(camera) for camera in cameras},
    }


def _robot(spec, path: Path) -> RobotInfo:
    if not isinstance(spec, dict):
        raise RecordingError(f"{path}: robot = {spec!r}; expected a mapping with footprint_width and footprint_length")
    unknown = set(spec) - ROBOT_KEYS
    if unknown:
        raise RecordingError(f"{path}: unknown key(s) robot.{sorted(unknown, key=repr)}; "
                             f"valid keys: {', '.join(sorted(ROBOT_KEYS))}")
    values = {}
    for key in ("footprint_width", "footprint_length", "base_height"):
        if key not in spec and key != "base_height":
            raise RecordingError(f"{path}: robot.{key} is missing; expected a length in metres > 0")
        value = spec.get(key, 0.0)
        number = value if _is_number(value) else None
        if number is None or not math.isfinite(number) or (key != "base_height" and number <= 0):
            raise RecordingError(
                f"{path}: robot.{key} = {value!r}; expected a finite number of metres"
                + (" > 0" if key != "base_height" else "")
            )
        values[key] = float(number)
    return RobotInfo(**values)


def _camera(name: str, spec, path: Path) -> CameraInfo:
    where = f"{path}: cameras.{name}"
    if not isinstance(spec, dict):
        raise RecordingError(f"{where} = {spec!r}; expected a mapping with {', '.join(sorted(CAMERA_KEYS))}")
    unknown = set(spec) - CAMERA_KEYS
    missing = {"width", "height", "K", "T_base_camera"} - set(spec)
    if unknown or missing:
        what = f"unknown key(s) {sorted(unknown, key=repr)}" if unknown else f"missing key(s) {sorted(missing)}"
        raise RecordingError(f"{where}: {what}; valid keys: {', '.join(sorted(CAMERA_KEYS))}")
    if not name or "/" in name or name in (".", ".."):
        raise RecordingError(f"{where}: camera name '{name}' cannot name a folder; expected e.g. 'front'")
    size = {}
    for key in ("width", "height"):
        value = spec[key]
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise RecordingError(f"{where}.{key} = {value!r}; expected a whole number of pixels > 0")
        size[key] = value
    use, weight = spec.get("use_for_training", True), spec.get("weight", 1)
    if not isinstance(use, bool):
        raise RecordingError(f"{where}.use_for_training = {use!r}; expected true or false")
    if not isinstance(weight, int) or isinstance(weight, bool) or weight < 1:
        raise RecordingError(f"{where}.weight = {weight!r}; expected a whole number >= 1")
    K, T = spec["K"], spec["T_base_camera"]
    try:
        if not (isinstance(K, list) and all(_is_number(k) for k in K)):
            raise InputError(f"{where}.K = {K!r}: expected a list of 9 numbers [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
        K = check_intrinsics(K, what=f"{where}.K")
        if not (isinstance(T, list) and all(_is_number(v) for v in T)):
            raise InputError(f"{where}.T_base_camera = {T!r}: expected 7 numbers [x, y, z, qx, qy, qz, qw]")
        T = Pose.from_list(T, what=f"{where}.T_base_camera")
    except InputError as exc:
        raise RecordingError(str(exc)) from None
    return CameraInfo(name=name, K=K, T_base_camera=T, use_for_training=use, weight=weight, **size)


def _is_number(value) -> bool:
    """An int or float that converts to a float (10**400 would raise OverflowError); not a bool."""
    return isinstance(value, float) or (isinstance(value, int) and not isinstance(value, bool) and abs(value) < 2**1023)


def _camera_yaml(camera: CameraInfo) -> dict:
    return {
        "width": int(camera.width), "height": int(camera.height),
        "K": [float(k) for k in np.asarray(camera.K).ravel()],
        "T_base_camera": camera.T_base_camera.to_list(),
        "use_for_training": bool(camera.use_for_training), "weight": int(camera.weight),
    }

