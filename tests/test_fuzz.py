"""Fuzzing what a user or an attacker hands the system: configs, recordings, robot states.

Every input either loads or fails with the project's own error (a `WvnError`) whose
message names the file and the field; never another exception, a hang or a NaN.

Profiles: ``WVN_FUZZ=ci`` (the default: derandomized, a fixed number of examples, no
example database, so a CI run is reproducible and quick) and ``WVN_FUZZ=deep`` (random,
many examples, for a long hunt: ``WVN_FUZZ=deep .venv/bin/python -m pytest tests/test_fuzz.py``).
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wvn_builtins.scores.traction import TractionScore
from wvn_plugins.config import Config, load_config
from wvn_plugins.core.errors import ConfigError, InputError, RecordingError, WvnError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.data.recording import Recording, RecordingWriter, RobotInfo
from wvn_plugins.core.types import CameraInfo, RobotState
from tests.support.yaml_checks import assert_not_valid_yaml_anywhere

PROFILES = {
    "ci": settings(derandomize=True, database=None, deadline=None, max_examples=60,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]),
    "deep": settings(deadline=None, max_examples=3000,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]),
}
FUZZ = PROFILES[os.environ.get("WVN_FUZZ", "ci")]


def examples(n: int) -> settings:
    """`n` examples in the ci profile; the deep profile keeps its own count."""
    return settings(FUZZ, max_examples=n) if os.environ.get("WVN_FUZZ", "ci") == "ci" else FUZZ


# --- values a hostile or careless file may hold ---------------------------------------------

FLOATS = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 1e308, -1e308, 5e-324, 1e-300, float("nan"), float("inf"), -float("inf")])
INTS = st.integers() | st.sampled_from([0, -1, 2**31, 2**63, 2**64, 10**40, -(10**40), 10**400])
TEXT = st.text(max_size=12) | st.sampled_from(
    ["", " ", "nan", "inf", "-inf", "1e999", "0x10", "NaN", "null", "~", "yes", "\x00", "é", "日本",
     "\u202e", "os:system", "wvn_plugins.cli:main", "../../etc/passwd", "!!python/object:os.system"])
SCALARS = st.none() | st.booleans() | INTS | FLOATS | TEXT
KEYS = TEXT | INTS | st.booleans() | st.none()
GARBAGE = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                       | st.dictionaries(KEYS, inner, max_size=4), max_leaves=12)


def paths_of(tree: dict, prefix=()) -> list[tuple]:
    """Every key path in a nested dict."""
    out = []
    for key, value in tree.items():
        out.append(prefix + (key,))
        if isinstance(value, dict):
            out += paths_of(value, prefix + (key,))
    return out


def set_path(tree: dict, path: tuple, value) -> None:
    for key in path[:-1]:
        tree = tree[key]
    tree[path[-1]] = value


# --- the config loader --------------------------------------------------------------------------

BASE = load_config({"backbone": {"name": "multiscale"}, "subsampler": {"name": "slic"}}).model_dump()  # params filled
BASE_PATHS = paths_of(BASE)
INJECTED = re.compile(r"[\x00-\x1f]")


def check_config_error(error: ConfigError, path: tuple) -> None:
    """The message names where the problem is: the mutated key or one above it."""
    message = str(error)
    assert message and "Traceback" not in message
    dotted = [".".join(map(str, path[:n])) for n in range(len(path), 0, -1)]
    assert any(d in message for d in dotted) or str(path[0]) in message, (path, message)


def load_or_config_error(source, overrides=()) -> Config | ConfigError:
    try:
        return load_config(source, list(overrides))
    except ConfigError as exc:
        return exc


@examples(100)
@given(data=st.data())
def test_fuzz_config_dict_with_garbage_at_any_key(data):
    """A valid config with one key set to garbage: loads, or a ConfigError naming the key."""
    raw = yaml.safe_load(yaml.safe_dump(BASE))
    path = data.draw(st.sampled_from(BASE_PATHS), label="path")
    value = data.draw(GARBAGE, label="value")
    set_path(raw, path, value)
    result = load_or_config_error(raw)
    if isinstance(result, ConfigError):
        check_config_error(result, path)
    else:
        assert_sane(result)


@examples(60)
@given(data=st.data())
def test_fuzz_config_dict_with_unknown_keys_anywhere(data):
    raw = yaml.safe_load(yaml.safe_dump(BASE))
    parents = [()] + [p for p in BASE_PATHS if isinstance(_get(raw, p), dict)]
    parent = data.draw(st.sampled_from(parents), label="parent")
    key = data.draw(KEYS.filter(lambda k: k not in (_get(raw, parent) or {}) and k != "extends"), label="key")
    target = _get(raw, parent)
    target[key] = data.draw(GARBAGE, label="value")
    result = load_or_config_error(raw)
    if parent and parent[-1] == "params" and isinstance(key, str) and key in _plugin_params(raw, parent):
        return  # a real parameter of the plugin: checked by the test above
    assert isinstance(result, ConfigError), f"unknown key {key!r} under {parent} was accepted"
    check_config_error(result, parent + (key,))


def _get(tree, path):
    for key in path:
        tree = tree[key]
    return tree


def _plugin_params(raw, parent):
    from wvn_plugins.plugin.registry import get_registry

    slot = parent[0]
    return get_registry().get(slot, raw[slot]["name"]).cls.Params.model_fields


@examples(100)
@given(value=GARBAGE)
def test_fuzz_config_entirely_random(value):
    result = load_or_config_error(value) if isinstance(value, dict) else None
    if result is None:  # not a mapping: given as a file, it must be refused
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "c.yaml"
            path.write_text(yaml.safe_dump(value, allow_unicode=True))
            result = load_or_config_error(path)
            assert isinstance(result, ConfigError) and str(path) in str(result)
    elif isinstance(result, Config):
        assert_sane(result)


YAML_TOKENS = st.sampled_from([
    "extends: offline\n", "learning:\n", "  lr: ", "  hidden: [", "]", "{", "}", "- ", ": ", "\n", "  ",
    "&a ", "*a ", "!!python/object/apply:os.system ['true']", "!!python/name:os.system", "!!binary aGk=",
    "!!set {a}", "!!omap [a: 1]", "!!float nan", ".inf", ".nan", "1e999", "0o17", "0x1F", "~", "null",
    "\"\\x00\"", "'é'", "日本: 1\n", "? [a]\n: b\n", "--- \n", "...\n", "%YAML 1.1\n", "\t", "#c\n",
    "backbone: os:system\n", "backbone: {name: wvn_plugins.cli:main}\n", "<<: *a\n", "runtime: {threads: ",
    "99999999999999999999999999999", "-1", "true", "2001-12-14", "mission: {image_max_age: ",
    "!!bool maybe", "!!int abc", "!!timestamp 2001-99-99", "!!float nanx", "!!str", "!!null x",
])


@examples(150)
@given(parts=st.lists(YAML_TOKENS | st.text(max_size=6), min_size=1, max_size=25))
def test_fuzz_config_yaml_text(parts, tmp_path_factory):
    """Random YAML text: a Config, or a ConfigError naming the file; no object is ever built."""
    folder = Path(tempfile.mkdtemp(dir=_scratch(tmp_path_factory)))
    path = folder / "fuzz.yaml"
    path.write_bytes("".join(parts).encode("utf-8", errors="replace"))
    result = load_or_config_error(path)
    if isinstance(result, ConfigError):
        assert str(path) in str(result) or "config" in str(result)
    else:
        assert_sane(result)
    shutil.rmtree(folder)


_SCRATCH: list[Path] = []


def _scratch(tmp_path_factory) -> Path:
    if not _SCRATCH:
        _SCRATCH.append(tmp_path_factory.mktemp("fuzz"))
    return _SCRATCH[0]


@examples(80)
@given(items=st.lists(st.tuples(st.sampled_from(["learning.lr", "runtime.threads", "backbone", "a.b.c",
                                                  "learning", "backbone.params.x", "mission.d_mis", "",
                                                  "image_size", "image_size.0", "learning.hidden.0"])
                                | TEXT, st.sampled_from(["=", "", "=="]),
                                TEXT | st.sampled_from(["[1, 2", "{a: 1}", ".nan", ".inf", "1e999", "null",
                                                        "!!python/object/apply:os.system [true]"])),
                      max_size=4))
def test_fuzz_command_line_overrides(items):
    overrides = [key + sep + value for key, sep, value in items]
    result = load_or_config_error("offline", overrides)
    if isinstance(result, Config):
        assert_sane(result)


def assert_sane(config: Config) -> None:
    """What loads is usable: finite numbers within what the runtime can do."""
    def walk(value, where):
        if isinstance(value, float):
            assert math.isfinite(value), f"{where} = {value} loaded"
        elif isinstance(value, dict):
            for k, v in value.items():
                assert isinstance(k, str), f"key {k!r} under {where} loaded"
                walk(v, f"{where}.{k}")
        elif isinstance(value, list):
            for i, v in enumerate(value):
                walk(v, f"{where}.{i}")
    walk(config.model_dump(), "config")
    # what the runtime cannot do: a trainer loop that never ends, a seed torch refuses, a million
    # threads or overlays, a backbone input of 10^12 pixels
    learning, runtime = config.learning, config.runtime
    assert learning.train_rate <= 1000 and learning.seed < 2**63 and max(learning.hidden) <= 65536
    assert (runtime.threads or 1) <= 1024 and runtime.overlays <= 1000 and max(config.image_size) <= 4096


def test_every_config_key_against_every_nasty_value():
    """The whole grid, deterministically: each key of a resolved config set to each hostile value."""
    nasty = [10**400, 2**63, 10**12, float("nan"), float("inf"), -float("inf"), 1e308, -1, 0, 5e-324, "",
             None, True, [], {"a": {"b": 1}}]
    problems = []
    for path in BASE_PATHS:
        for value in nasty:
            raw = yaml.safe_load(yaml.safe_dump(BASE))
            set_path(raw, path, value)
            result = load_or_config_error(raw)
            if isinstance(result, ConfigError):
                check_config_error(result, path)
                continue
            try:
                assert_sane(result)
            except AssertionError as exc:
                problems.append(f"{'.'.join(map(str, path))} = {value!r}: {exc}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("value", ["!!float nanx", "!!int abc", "!!bool maybe", "!!timestamp 2001-99-99",
                                   "!!timestamp 2001-99-99x"])
def test_bad_tagged_yaml_values_are_a_config_error(tmp_path, value):
    """PyYAML raises ValueError or KeyError, not YAMLError, for these."""
    assert_not_valid_yaml_anywhere(tmp_path, value, f"version: {value}\n")


def test_recursive_yaml_aliases_are_refused_not_a_recursion_error(tmp_path):
    for i, text in enumerate(["a: &x {b: *x}\n", "extends: offline\nlearning: &x {hidden: *x}\n",
                              "extends: offline\ndescription: &x [*x]\n"]):
        path = tmp_path / f"r{i}.yaml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=re.escape(str(path))):
            load_config(path)


def test_yaml_alias_bomb_is_refused_quickly(tmp_path):
    """The 'billion laughs': nine levels of nine aliases would expand to 387 million strings."""
    lines = ["extends: offline", 'l0: &l0 ["ha","ha","ha","ha","ha","ha","ha","ha","ha"]']
    for i in range(1, 10):
        lines.append(f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}"] * 9) + "]")
    lines.append("description: *l9")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    import time

    start = time.monotonic()
    with pytest.raises(ConfigError, match="alias"):
        load_config(path)
    assert time.monotonic() - start < 5


def test_extends_that_names_a_device_or_a_folder_is_refused(tmp_path):
    for target in ("/dev/zero", "/dev/null", str(tmp_path)):
        path = tmp_path / "x.yaml"
        path.write_text(f"extends: {target}\n")
        with pytest.raises(ConfigError, match="regular file|not a file|cannot be read"):
            load_config(path)


# --- the recording reader -----------------------------------------------------------------------

W, H = 16, 12


def _camera(name="front") -> CameraInfo:
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1]])
    return CameraInfo(name=name, width=W, height=H, K=K,
                      T_base_camera=Pose.from_list([0.3, 0.0, 0.6, -0.5, 0.5, -0.5, 0.5]))


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("small") / "rec"
    rng = np.random.default_rng(0)
    with RecordingWriter(path, robot=RobotInfo(0.4, 0.8), cameras=[_camera()]) as writer:
        for i in range(12):
            t = 0.05 * i
            writer.add_state(RobotState(t, Pose.from_xyz_quat([0.1 * i, 0, 0], [0, 0, 0, 1]), (1.0, 0.0), (1.0, 0.0)))
            if i % 3 == 0:
                image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
                writer.add_frame("front", t, image)
                writer.add_label("front", t, np.where(image[..., 0] > 127, 255, 0).astype(np.uint8))
    return path


def open_and_stream(path: Path, lenient: bool) -> Recording | RecordingError:
    """Open and read every event; a RecordingError is returned, anything else propagates."""
    try:
        rec = Recording(path, lenient=lenient)
        skipped = []
        for event in rec.events(on_error=skipped.append):
            assert math.isfinite(event.t)
            if isinstance(event, RobotState):
                assert np.all(np.isfinite(event.T_world_base.matrix))
        for camera in rec.cameras:
            for frame in rec.frames(camera, on_error=skipped.append):
                assert frame.image.shape == (H, W, 3) and frame.image.dtype == np.uint8
                rec.label_for(camera, frame.t)
        rec.skipped_while_streaming = skipped
        return rec
    except RecordingError as exc:
        return exc


def assert_names(error: WvnError, *fragments: str) -> None:
    message = str(error)
    assert any(f in message for f in fragments), (fragments, message)


META_PATHS = None


@examples(80)
@given(data=st.data())
def test_fuzz_recording_yaml(small_recording, data):
    meta = yaml.safe_load((small_recording / "recording.yaml").read_text())
    paths = paths_of(meta) + [("cameras", "front", "K", i) for i in range(9)] \
        + [("cameras", "front", "T_base_camera", i) for i in range(7)]
    path = data.draw(st.sampled_from(paths), label="path")
    value = data.draw(GARBAGE, label="value")
    delete = data.draw(st.booleans(), label="delete") and not isinstance(path[-1], int)
    parent = _get(meta, path[:-1])
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    with tempfile.TemporaryDirectory() as folder:
        rec = Path(folder) / "rec"
        shutil.copytree(small_recording, rec)
        (rec / "recording.yaml").write_text(yaml.safe_dump(meta, allow_unicode=True))
        for lenient in (False, True):
            result = open_and_stream(rec, lenient)
            if isinstance(result, RecordingError):
                key = next((str(k) for k in reversed(path) if isinstance(k, str) and k != "front"), "front")
                assert_names(result, "recording.yaml")
                assert_names(result, key, "front", "cameras", "images", "labels")
            else:
                cam = result.cameras.get("front")
                if cam is not None:
                    assert np.all(np.isfinite(cam.K)) and np.all(np.isfinite(cam.T_base_camera.matrix))
                assert math.isfinite(result.robot.footprint_width) and result.robot.footprint_width > 0


NASTY = [10**400, -(10**400), 2**63, float("nan"), float("inf"), -1, 0, 1e-320, "", "1", None, True, [], {},
         [1] * 9, {"a": 1}, {"": None, 0: None, None: 1}, "é" * 3]


def test_every_recording_yaml_key_against_every_nasty_value(small_recording, tmp_path):
    """The whole grid, deterministically: a value no check expects must still give a RecordingError."""
    meta = yaml.safe_load((small_recording / "recording.yaml").read_text())
    paths = paths_of(meta) + [("cameras", "front", "K", i) for i in (0, 2, 8)] \
        + [("cameras", "front", "T_base_camera", i) for i in (0, 3, 6)]
    rec = tmp_path / "rec"
    shutil.copytree(small_recording, rec)
    loaded = 0
    for path in paths:
        for value in NASTY:
            changed = yaml.safe_load(yaml.safe_dump(meta))
            _get(changed, path[:-1])[path[-1]] = value
            (rec / "recording.yaml").write_text(yaml.safe_dump(changed, allow_unicode=True))
            try:
                recording = Recording(rec)
            except RecordingError as exc:
                assert "recording.yaml" in str(exc) or "images" in str(exc), (path, value, str(exc))
                continue
            loaded += 1
            for cam in recording.cameras.values():
                assert np.all(np.isfinite(cam.K)) and np.all(np.isfinite(cam.T_base_camera.matrix)), (path, value)
    assert 0 < loaded < len(paths) * len(NASTY) / 2


CELLS = TEXT | FLOATS.map(repr) | INTS.map(str) | st.sampled_from(["", "1,2", '"', "1e999", " 1.0 ", "0x1"])


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


def _write_rows(path: Path, rows) -> None:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    path.write_bytes(buffer.getvalue().encode("utf-8", errors="replace"))


def damage_csv(rows: list[list[str]], data, cells=CELLS) -> tuple[list[list[str]], bytes | None, str]:
    """One random kind of damage to a CSV's rows; returns rows or raw bytes, and what was done."""
    kind = data.draw(st.sampled_from(["cell", "cell", "drop_column", "rename_column", "swap_rows",
                                      "short_row", "long_row", "blank", "truncate", "bytes", "nul",
                                      "duplicate_row", "zero_quaternion", "header_only", "empty"]), label="damage")
    rows = [list(r) for r in rows]
    n = len(rows)
    if kind == "cell":
        i = data.draw(st.integers(1, n - 1))
        j = data.draw(st.integers(0, len(rows[0]) - 1))
        rows[i][j] = data.draw(cells)
    elif kind == "drop_column":
        j = data.draw(st.integers(0, len(rows[0]) - 1))
        rows = [r[:j] + r[j + 1:] for r in rows]
    elif kind == "rename_column":
        j = data.draw(st.integers(0, len(rows[0]) - 1))
        rows[0][j] = data.draw(TEXT)
    elif kind == "swap_rows" and n > 2:
        i = data.draw(st.integers(1, n - 2))
        rows[i], rows[i + 1] = rows[i + 1], rows[i]
    elif kind == "short_row":
        i = data.draw(st.integers(1, n - 1))
        rows[i] = rows[i][: data.draw(st.integers(0, len(rows[i]) - 1))]
    elif kind == "long_row":
        rows[data.draw(st.integers(1, n - 1))].append("1")
    elif kind == "blank":
        rows.insert(data.draw(st.integers(1, n)), [])
    elif kind == "duplicate_row":
        i = data.draw(st.integers(1, n - 1))
        rows.insert(i, list(rows[i]))
    elif kind == "zero_quaternion" and "qx" in rows[0]:
        i = data.draw(st.integers(1, n - 1))
        for c in ("qx", "qy", "qz", "qw"):
            rows[i][rows[0].index(c)] = "0"
    elif kind == "header_only":
        rows = rows[:1]
    elif kind == "empty":
        return rows, b"", kind
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    raw = buffer.getvalue().encode("utf-8", errors="replace")
    if kind == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    elif kind == "bytes":
        at = data.draw(st.integers(0, len(raw)))
        raw = raw[:at] + data.draw(st.binary(min_size=1, max_size=8)) + raw[at:]
    elif kind == "nul":
        at = data.draw(st.integers(0, len(raw)))
        raw = raw[:at] + b"\x00" + raw[at:]
    return rows, raw, kind


@examples(120)
@given(data=st.data())
def test_fuzz_states_csv(small_recording, data):
    rows = _rows(small_recording / "states.csv")
    _, raw, kind = damage_csv(rows, data)
    with tempfile.TemporaryDirectory() as folder:
        rec = Path(folder) / "rec"
        shutil.copytree(small_recording, rec)
        (rec / "states.csv").write_bytes(raw)
        strict = open_and_stream(rec, lenient=False)
        lenient = open_and_stream(rec, lenient=True)
        for result in (strict, lenient):
            if isinstance(result, RecordingError):
                assert_names(result, "states.csv")
                assert re.search(r"line \d+|cannot be read|missing", str(result)), str(result)
        if isinstance(lenient, Recording):
            for problem in lenient.problems:
                assert isinstance(problem, RecordingError) and "states.csv line" in str(problem)
            if isinstance(strict, Recording):
                assert lenient.state_count == strict.state_count and not lenient.problems
        if kind in ("cell", "short_row", "long_row", "nul", "truncate", "zero_quaternion") \
                and isinstance(strict, RecordingError) and "line 1:" not in str(strict):
            # one bad data row: the lenient reader skips it and keeps the others
            assert isinstance(lenient, Recording), str(lenient)
            passed_on = re.search(r"column '(vx|vy|cmd_vx|cmd_vy)' = .*finite|earlier than the previous", str(strict))
            assert lenient.problems or passed_on, str(strict)  # lenient: non-finite velocities go to the score
            if kind != "truncate":
                assert lenient.state_count >= len(rows) - 3  # only the damaged row is lost


IMAGE_DAMAGE = st.sampled_from(["random", "truncate", "flip", "empty", "gif", "bmp", "wrong_size", "grey",
                                "jpeg_truncated", "text", "zero_header"])


def damaged_image(original: bytes, kind: str, data) -> bytes:
    from PIL import Image

    image = Image.open(io.BytesIO(original)).convert("RGB")
    buffer = io.BytesIO()
    if kind == "random":
        return data.draw(st.binary(max_size=200))
    if kind == "truncate":
        return original[: data.draw(st.integers(0, len(original) - 1))]
    if kind == "flip":
        at = data.draw(st.integers(8, len(original) - 1))
        return original[:at] + bytes([original[at] ^ 0xFF]) + original[at + 1:]
    if kind == "empty":
        return b""
    if kind == "text":
        return b"this is not an image\n"
    if kind == "zero_header":
        return b"\x89PNG\r\n\x1a\n" + b"\x00" * 40
    if kind in ("gif", "bmp"):
        image.save(buffer, format=kind.upper())
    elif kind == "wrong_size":
        image.resize((W + 1, H)).save(buffer, format="PNG")
    elif kind == "grey":
        image.convert("L").save(buffer, format="PNG")
    elif kind == "jpeg_truncated":
        image.save(buffer, format="JPEG")
        return buffer.getvalue()[: data.draw(st.integers(2, len(buffer.getvalue()) - 1))]
    return buffer.getvalue()


@examples(80)
@given(data=st.data())
def test_fuzz_index_csv_and_image_files(small_recording, data):
    which = data.draw(st.sampled_from(["images", "labels"]), label="which")
    index = small_recording / which / "front" / "index.csv"
    rows = _rows(index)
    target = data.draw(st.sampled_from(["index", "file"]), label="target")
    with tempfile.TemporaryDirectory() as folder:
        rec = Path(folder) / "rec"
        shutil.copytree(small_recording, rec)
        if target == "index":
            file_cells = CELLS | st.sampled_from(["/etc/passwd", "../../recording.yaml", "../index.csv",
                                                  "000000.png/..", ".", "", "/dev/zero", "nope.png"])
            _, raw, _ = damage_csv(rows, data, cells=file_cells)
            (rec / which / "front" / "index.csv").write_bytes(raw)
        else:
            name = data.draw(st.sampled_from([r[1] for r in rows[1:]]), label="file")
            file = rec / which / "front" / name
            kind = data.draw(IMAGE_DAMAGE, label="image damage")
            file.write_bytes(damaged_image(file.read_bytes(), kind, data))
        for lenient in (False, True):
            result = open_and_stream(rec, lenient)
            if isinstance(result, RecordingError):
                assert_names(result, "index.csv", ".png", ".jpg", str(rec))
            else:
                for problem in result.problems + result.skipped_while_streaming:
                    assert isinstance(problem, RecordingError)
                    assert_names(problem, "index.csv")


def test_index_cannot_name_a_file_outside_its_folder(small_recording, tmp_path):
    rec = tmp_path / "rec"
    shutil.copytree(small_recording, rec)
    outside = tmp_path / "elsewhere.png"
    shutil.copy(rec / "images" / "front" / "000000.png", outside)
    rows = _rows(rec / "images" / "front" / "index.csv")
    rows[1][1] = str(outside)
    rows[2][1] = "../../../elsewhere.png"
    _write_rows(rec / "images" / "front" / "index.csv", rows)
    with pytest.raises(RecordingError, match="line 2.*outside"):
        Recording(rec)
    lenient = Recording(rec, lenient=True)
    images = [str(p) for p in lenient.problems if "images/front/index.csv line" in str(p)]
    assert len(images) == 2 and all("outside" in p for p in images)
    assert all("no frame at that time" in str(p) for p in lenient.problems if str(p) not in images)
    assert lenient.frame_count("front") == len(rows) - 3


def test_truncated_jpeg_does_not_decode_as_a_grey_picture(small_recording, tmp_path):
    """Some libjpeg builds fill a truncated JPEG with grey and only warn: it must count as undecodable."""
    from PIL import Image

    rec = tmp_path / "rec"
    shutil.copytree(small_recording, rec)
    rows = _rows(rec / "images" / "front" / "index.csv")
    for i, row in enumerate(rows[1:3]):
        image = Image.open(rec / "images" / "front" / row[1]).convert("RGB")
        buffer = io.BytesIO()
        image.save(buffer, format="JPEG", quality=95)
        data = buffer.getvalue()
        row[1] = row[1].replace(".png", ".jpg")
        (rec / "images" / "front" / row[1]).write_bytes(data[: len(data) * 2 // 3] if i == 0 else data)
    _write_rows(rec / "images" / "front" / "index.csv", rows)
    skipped = []
    frames = list(Recording(rec).frames("front", on_error=skipped.append))
    assert len(frames) == len(rows) - 2  # the complete JPEG reads, the truncated one does not
    assert len(skipped) == 1 and rows[1][1] in str(skipped[0]) and "does not decode" in str(skipped[0])


# --- the traction score -----------------------------------------------------------------------

VELOCITY = st.none() | st.tuples(FLOATS, FLOATS) | st.tuples(
    st.floats(-3, 3, allow_nan=False), st.floats(-3, 3, allow_nan=False))
TIME_STEP = st.sampled_from([0.0, 0.002, 0.02, 0.1, 10.0, 1e6, 1e300, 5e-324]) | st.floats(-1.0, 2.0)
TRACTION_PARAMS = st.fixed_dictionaries({}, optional={
    "k": st.floats(1e-3, 1e6), "v_thr": st.floats(0, 10), "max_velocity": st.floats(1e-6, 1e6),
    "process_noise": st.floats(1e-9, 1e9), "measurement_noise": st.floats(1e-9, 1e9),
    "x0": st.floats(0, 1e6), "p0": st.floats(0, 1e6), "huber_delta": st.none() | st.floats(1e-6, 1e6),
    "pairing": st.sampled_from(["nearest", "latest"]), "max_pair_gap": st.floats(1e-6, 1e6),
    "filter": st.sampled_from(["time_aware", "per_sample"]), "reference_period": st.floats(1e-6, 1e3),
})


@examples(200)
@given(params=TRACTION_PARAMS, start=st.sampled_from([0.0, -1e9, 1.7e9, 1e300]) | st.floats(-1e6, 1e6),
       stream=st.lists(st.tuples(TIME_STEP, VELOCITY, VELOCITY, st.booleans()), max_size=60),
       bad_time=st.sampled_from([None, float("nan"), float("inf"), -float("inf")]))
def test_fuzz_traction_stream(params, start, stream, bad_time):
    """Every tau finite in [0, 1]; time going back (or not finite) is an InputError, nothing else."""
    score = TractionScore(TractionScore.Params(**params))
    t, latest = start, -math.inf
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for step, v, cmd, with_pose in stream:
            t = t + step
            state = RobotState(t, Pose.identity() if with_pose else None, v=v, cmd=cmd)
            if not math.isfinite(t) or t < latest:
                with pytest.raises(InputError, match="time order|finite"):
                    score.update(state)
                t = latest if math.isfinite(latest) else start
                continue
            latest = t
            check_scores(score.update(state), score)
        if bad_time is not None:
            with pytest.raises(InputError, match="t = "):
                score.update(RobotState(bad_time, Pose.identity(), v=(1.0, 0.0), cmd=(1.0, 0.0)))
        check_scores(score.flush(), score)
    assert all(isinstance(n, int) and n >= 0 for n in score.skipped.values())


def check_scores(scored, score) -> None:
    for s in scored:
        assert math.isfinite(s.tau) and 0.0 <= s.tau <= 1.0, s.tau
        assert math.isfinite(s.t)
    assert math.isfinite(score._x) and math.isfinite(score._P), (score._x, score._P)


@examples(40)
@given(stream=st.lists(st.tuples(st.floats(0.001, 0.2), st.tuples(FLOATS, FLOATS), st.tuples(FLOATS, FLOATS)),
                       min_size=2, max_size=40), cut=st.integers(0, 40))
def test_fuzz_traction_checkpoint_round_trip(stream, cut):
    """A score restored from its state_dict mid-stream gives the same taus as one that ran on."""
    import torch

    a = TractionScore()
    b = None
    t, out_a, out_b = 0.0, [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for i, (dt, v, cmd) in enumerate(stream):
            t += dt
            state = RobotState(t, Pose.identity(), v=v, cmd=cmd)
            if i == cut:
                path = io.BytesIO()
                torch.save(a.state_dict(), path)
                path.seek(0)
                b = TractionScore()
                b.load_state_dict(torch.load(path, weights_only=True))
            out_a += [s.tau for s in a.update(state)]
            if b is not None:
                out_b += [s.tau for s in b.update(state)]
    if b is not None:
        assert out_a[len(out_a) - len(out_b):] == out_b
