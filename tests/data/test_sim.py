"""The simulator: ground truth, the drive, determinism, the recording it writes, the CLI."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from wvn_plugins.data import sim
from wvn_plugins.core.errors import InputError
from wvn_plugins.data.recording import Recording

# SPEC section 5 label values per class, written out here rather than taken from sim.LABELS
EXPECTED_LABEL = {sim.GRASS: 255, sim.TALL_GRASS: 255, sim.PATH: 255, sim.MUD: 0, sim.TRUNK: 0, sim.BUSH: 0,
                  sim.WALL: 0, sim.SKY: 127}


@pytest.fixture(scope="module")
def bare_world():
    """A world of 20 m without obstacles: every ray ends on the ground or in the sky."""
    world = sim.make_world(4, 20.0)
    return dataclasses.replace(world, trunks=np.zeros((0, 5)), bushes=np.zeros((0, 6)), walls=np.zeros((0, 7)))


def ground_points(camera, T_world_camera):
    """Where each pixel's ray meets the ground, computed here from K and the pose alone (NaN above the horizon)."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    rays = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).astype(float) @ np.linalg.inv(camera.K).T
    d = rays @ T_world_camera.rotation.T
    o = T_world_camera.translation
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[:, 2] < 0, -o[2] / d[:, 2], np.nan)
    return (o + t[:, None] * d)[:, :2]


def project(camera, T_world_camera, point):
    p = T_world_camera.inverse().apply(np.array([point]))[0]
    u, v, w = camera.K @ p
    return int(round(v / w)), int(round(u / w))  # row, column


def test_every_ground_pixel_shows_the_terrain_under_it_and_sky_is_above_the_horizon(bare_world):
    camera = sim.front_camera(160, 120)
    route = bare_world.route
    for k in (0, 120, 240):  # a few poses along the route
        T = sim.base_pose(*route[k]) @ camera.T_base_camera
        image, label, cls = sim.render(bare_world, camera, T)
        xy = ground_points(camera, T)
        below = np.isfinite(xy[:, 0])
        expected = bare_world.terrain(xy[below])
        assert (cls.ravel()[below] != expected).sum() <= 2  # float ties on a class edge at most
        assert set(np.unique(cls.ravel()[below])) >= {sim.PATH, sim.GRASS}
        horizon = camera.K[1, 2] - camera.K[1, 1] * math.tan(math.radians(20))
        rows = np.arange(camera.height)
        assert np.all(label[rows < horizon - 1] == 127) and np.all(cls[rows < horizon - 1] == sim.SKY)
        assert np.all(np.isin(label[rows > horizon + 1], (0, 255)))
        for c, value in EXPECTED_LABEL.items():
            assert np.all(label[cls == c] == value)
        assert image.shape == (120, 160, 3) and image.dtype == np.uint8


def test_a_trunk_ahead_occludes_the_ground_and_the_sky(bare_world):
    camera = sim.front_camera(160, 120)
    T = sim.base_pose(0.0, 0.0, 0.0) @ camera.T_base_camera
    with_trunk = dataclasses.replace(bare_world, trunks=np.array([[3.0, 0.0, 0.25, 6.0, 1.0]]))
    _, label0, cls0 = sim.render(bare_world, camera, T)
    _, label1, cls1 = sim.render(with_trunk, camera, T)
    row, col = project(camera, T, (2.75, 0.0, 0.3))  # the trunk's near side, 0.3 m up
    assert cls1[row, col] == sim.TRUNK and label1[row, col] == 0
    hidden = ground_points(camera, T)[row * camera.width + col]  # where that ray would meet the ground, ~5 m on
    assert hidden[0] > 4.5 and cls0[row, col] == bare_world.terrain(hidden[None])[0] and label0[row, col] == 255
    assert label1[0, col] == 0 and label0[0, col] == 127  # it rises into the sky
    row, col = project(camera, T, (2.2, 0.0, 0.0))  # ground in front of the trunk stays ground
    assert cls1[row, col] == cls0[row, col] == bare_world.terrain(np.array([[2.2, 0.0]]))[0]
    row, col = project(camera, T, (3.0, 0.5, 0.3))  # beside it, too
    assert cls1[row, col] != sim.TRUNK


def test_mud_looks_like_a_darker_smoother_path(bare_world):
    camera = sim.front_camera(160, 120)
    mud = bare_world.mud[0]  # the patch on the route
    k = int(np.argmin(np.hypot(*(bare_world.route[:, :2] - mud).T))) - int(2.5 / sim.ROUTE_STEP)
    image, _, cls = sim.render(bare_world, camera, sim.base_pose(*bare_world.route[k]) @ camera.T_base_camera)
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(float)
    detail = np.abs(cv2.Laplacian(cv2.GaussianBlur(grey, (3, 3), 0.8), cv2.CV_64F))
    inner = cv2.erode(np.ones_like(grey), np.ones((5, 5)))  # stay off class edges
    mud_px = (cls == sim.MUD) & (cv2.erode((cls == sim.MUD).astype(np.uint8), np.ones((5, 5))) > 0) & (inner > 0)
    path_px = cv2.erode((cls == sim.PATH).astype(np.uint8), np.ones((5, 5))) > 0
    assert mud_px.mean() > 0.02 and path_px.mean() > 0.1
    assert grey[mud_px].mean() < 0.75 * grey[path_px].mean()
    assert detail[mud_px].mean() < 0.7 * detail[path_px].mean()
    hue = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 0].astype(float)
    assert abs(hue[mud_px].mean() - hue[path_px].mean()) < 15  # both earth-coloured (OpenCV hue 0..180)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A 20 s demonstration: long enough to enter and leave the mud on the route."""
    out = sim.simulate(tmp_path_factory.mktemp("demo") / "rec", seed=2, duration=20.0, size=(64, 48), fps=5.0,
                       heldout=3)
    return out, Recording(out), sim.make_world(2, 20.0)


def test_on_mud_the_robot_nearly_stops_while_the_command_persists(demo):
    _, rec, world = demo
    states = list(rec.states())
    xy = np.array([s.T_world_base.translation[:2] for s in states])
    v = np.array([s.v for s in states])
    cmd = np.array([s.cmd for s in states])
    on_mud = world.terrain(xy) == sim.MUD
    settled = on_mud & (np.convolve(on_mud, np.ones(25), "full")[: len(on_mud)] >= 25)  # 0.5 s into the mud
    assert settled.sum() >= 100  # over 2 s on mud
    assert np.median(v[settled, 0] / cmd[settled, 0]) < 0.3 and np.all(cmd[settled, 0] > 0.95)
    moving = ~on_mud & (cmd[:, 0] > 0.9)
    assert np.median(v[moving, 0] / cmd[moving, 0]) > 0.85
    left = np.flatnonzero(on_mud)[-1]
    assert left < len(states) - 50 and v[-1, 0] > 0.8  # the operator drove on
    # the pose integrates the measured body velocity
    yaw = np.array([2 * math.atan2(s.T_world_base.to_list()[5], s.T_world_base.to_list()[6]) for s in states])
    step = np.column_stack([v[:, 0] * np.cos(yaw) - v[:, 1] * np.sin(yaw), v[:, 0] * np.sin(yaw) + v[:, 1] * np.cos(yaw)])
    np.testing.assert_allclose(xy[1:], xy[:-1] + step[:-1] * 0.02, atol=1e-9)
    np.testing.assert_allclose(np.diff(np.unwrap(yaw)), [s.extra["wz"] * 0.02 for s in states[:-1]], atol=1e-9)


def test_the_recording_reads_back_with_labels_that_match_its_poses(demo):
    out, rec, world = demo
    camera = sim.front_camera(64, 48)
    assert list(rec.cameras) == ["front"] and rec.state_count == 1000 and rec.frame_count("front") == 100
    info = rec.cameras["front"]
    np.testing.assert_array_equal(info.K, camera.K)
    np.testing.assert_allclose(info.T_base_camera.matrix, camera.T_base_camera.matrix, atol=1e-12)
    poses = {s.t: s.T_world_base for s in rec.states()}
    for frame in list(rec.frames("front"))[::33]:
        label = rec.label_for("front", frame.t)
        image, expected, _ = sim.render(world, camera, poses[frame.t] @ camera.T_base_camera)
        np.testing.assert_array_equal(label, expected)
        assert np.abs(frame.image.astype(int) - image).mean() < 3  # only the sensor noise differs
    stems = sorted(p.name for p in (out / "heldout/images").iterdir())
    assert stems == sorted(p.name for p in (out / "heldout/labels").iterdir()) and len(stems) == 3
    assert stems == sorted(p.name for p in (out / "heldout/classes").iterdir())
    for k, name in enumerate(stems):
        label = cv2.imread(str(out / "heldout/labels" / name), cv2.IMREAD_UNCHANGED)
        assert label.shape == (48, 64) and {0, 255} <= set(np.unique(label)) <= {0, 127, 255}
        assert cv2.imread(str(out / "heldout/images" / name)).shape == (48, 64, 3)
        classes = cv2.imread(str(out / "heldout/classes" / name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(label, np.array([EXPECTED_LABEL[c] for c in range(8)], np.uint8)[classes])
        if k % 2:  # facing a mud patch
            assert (classes == sim.MUD).mean() > 0.005


def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    kw = dict(duration=2.0, size=(48, 36), heldout=2, rear="infer")
    a = files(sim.simulate(tmp_path / "a", seed=5, **kw))
    b = files(sim.simulate(tmp_path / "b", seed=5, **kw))
    assert a == b and len(a) > 80
    c = files(sim.simulate(tmp_path / "c", seed=6, **kw))
    assert c[next(k for k in c if k.name == "states.csv")] != a[next(k for k in a if k.name == "states.csv")]
    w5, w6 = sim.make_world(5, 30.0), sim.make_world(6, 30.0)
    assert np.abs(w5.route[-1, :2] - w6.route[-1, :2]).max() > 0.5 and len(w5.trunks) and len(w6.trunks)
    assert not np.allclose(w5.trunks[:3, :2], w6.trunks[:3, :2])
    for world in (w5, w6):  # obstacles line the whole trail, clear of it
        gap = np.hypot(*(world.trunks[:, None, :2] - world.route[None, :, :2]).transpose(2, 0, 1))
        along = gap.argmin(1) * sim.ROUTE_STEP
        assert along.min() < 8 and along.max() > 32 and np.all(gap.min(1) - world.trunks[:, 2] > 1.5)


def test_cli_writes_a_recording_and_refuses_bad_options(tmp_path):
    cli = [sys.executable, "-m", "wvn_plugins.cli", "sim"]
    done = subprocess.run([*cli, str(tmp_path / "rec"), "--seed", "3", "--duration", "2", "--size", "48x36",
                           "--rear-camera", "--heldout", "2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "100 states, 20 frames of 'front', 20 frames of 'rear'; 2 held-out views" in done.stdout
    meta = yaml.safe_load((tmp_path / "rec/recording.yaml").read_text())
    assert meta["cameras"]["rear"]["use_for_training"] is False and meta["cameras"]["front"]["width"] == 48
    done = subprocess.run([*cli, str(tmp_path / "rec2"), "--size", "48by36"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "size '48by36': expected WIDTHxHEIGHT" in done.stderr
    with pytest.raises(InputError, match="rate a whole multiple of fps"):
        sim.simulate(tmp_path / "rec3", fps=7.0, rate=50.0)
    with pytest.raises(InputError, match="seed = -1"):
        sim.simulate(tmp_path / "rec3", seed=-1)
