"""The simulator: ground truth, the drive, determinism, the recording it writes, the world families, the camera
options, the CLI."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from wvn_plugins.core.errors import InputError
from wvn_plugins.data import sim
from wvn_plugins.data.recording import Recording
from wvn_plugins.data.worlds import FAMILIES, read_classes

from tests.support.assets import ASSETS

# SPEC section 5 label values per class, written out here rather than taken from sim.LABELS
EXPECTED_LABEL = {sim.GRASS: 255, sim.TALL_GRASS: 255, sim.PATH: 255, sim.MUD: 0, sim.TRUNK: 0, sim.BUSH: 0,
                  sim.WALL: 0, sim.SKY: 127, sim.IVY: 255, sim.BRUSHWOOD: 0, sim.LEAF_LITTER: 255, sim.FOREST_FLOOR: 255,
                  sim.BOG: 0, sim.LOG: 0, sim.ROOT: 0}
LABEL_OF = np.array([EXPECTED_LABEL[c] for c in range(len(sim.CLASS_NAMES))], np.uint8)


@pytest.fixture(scope="module")
def bare_world():
    """A world of 20 m without obstacles: every ray ends on the ground or in the sky."""
    world = sim.make_world(4, 20.0)
    return dataclasses.replace(world, obstacles=())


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


@pytest.mark.parametrize("optics", [{}, {"focal": (110.0, 140.0), "camera_height": 1.3, "pitch": 8.0},
                                    {"focal": 90.0, "camera_height": 0.25, "pitch": 35.0}])
def test_every_ground_pixel_shows_the_terrain_under_it_and_sky_is_above_the_horizon(bare_world, optics):
    camera = sim.front_camera(160, 120, **optics)
    route = bare_world.route
    for k in (0, 120, 240):  # a few poses along the route
        T = sim.base_pose(*route[k]) @ camera.T_base_camera
        image, label, cls = sim.render(bare_world, camera, T)
        xy = ground_points(camera, T)
        below = np.isfinite(xy[:, 0])
        expected = bare_world.terrain(xy[below])
        assert (cls.ravel()[below] != expected).sum() <= 2  # float ties on a class edge at most
        assert set(np.unique(cls.ravel()[below])) >= {sim.PATH, sim.GRASS}
        horizon = camera.K[1, 2] - camera.K[1, 1] * math.tan(math.radians(optics.get("pitch", 20.0)))
        rows = np.arange(camera.height)
        assert np.all(label[rows < horizon - 1] == 127) and np.all(cls[rows < horizon - 1] == sim.SKY)
        assert np.all(np.isin(label[rows > horizon + 1], (0, 255)))
        for c, value in EXPECTED_LABEL.items():
            assert np.all(label[cls == c] == value)
        assert image.shape == (120, 160, 3) and image.dtype == np.uint8


def test_a_trunk_ahead_occludes_the_ground_and_the_sky(bare_world):
    camera = sim.front_camera(160, 120)
    T = sim.base_pose(0.0, 0.0, 0.0) @ camera.T_base_camera
    with_trunk = dataclasses.replace(bare_world, obstacles=(sim.Obstacles(sim.TRUNK, "pillar", np.array([[3.0, 0.0, 0.25, 6.0, 1.0]])),))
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
        np.testing.assert_array_equal(label, LABEL_OF[classes])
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
    t5, t6 = w5.rows(sim.TRUNK), w6.rows(sim.TRUNK)
    assert np.abs(w5.route[-1, :2] - w6.route[-1, :2]).max() > 0.5 and len(t5) and len(t6)
    assert not np.allclose(t5[:3, :2], t6[:3, :2])
    for world, trunks in ((w5, t5), (w6, t6)):  # obstacles line the whole trail, clear of it
        gap = np.hypot(*(trunks[:, None, :2] - world.route[None, :, :2]).transpose(2, 0, 1))
        along = gap.argmin(1) * sim.ROUTE_STEP
        assert along.min() < 8 and along.max() > 32 and np.all(gap.min(1) - trunks[:, 2] > 1.5)


def test_cli_writes_a_recording_and_refuses_bad_options(tmp_path):
    cli = [sys.executable, "-m", "wvn_plugins.cli", "sim"]
    done = subprocess.run([*cli, str(tmp_path / "rec"), "--seed", "3", "--duration", "2", "--size", "48x36",
                           "--rear-camera", "--heldout", "2", "--world", "photo", "--focal", "40,44", "--pitch", "15",
                           "--camera-height", "0.8"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "100 states, 20 frames of 'front', 20 frames of 'rear'; 2 held-out views" in done.stdout
    assert "sim photo:   0%|" in done.stderr and "0/42" in done.stderr  # a progress bar over 40 frames, 2 views
    meta = yaml.safe_load((tmp_path / "rec/recording.yaml").read_text())
    assert meta["cameras"]["rear"]["use_for_training"] is False and meta["cameras"]["front"]["width"] == 48
    assert meta["cameras"]["front"]["K"][:5] == [40.0, 0.0, 23.5, 0.0, 44.0] and meta["cameras"]["rear"]["K"][4] == 44.0
    assert meta["cameras"]["front"]["T_base_camera"][2] == 0.8 and meta["cameras"]["rear"]["T_base_camera"][:3] == [-0.3, 0.0, 0.8]
    assert yaml.safe_load((tmp_path / "rec/heldout/classes.yaml").read_text())["world"] == "photo"
    done = subprocess.run([*cli, str(tmp_path / "rec2"), "--size", "48by36"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "size '48by36': expected WIDTHxHEIGHT" in done.stderr
    done = subprocess.run([*cli, str(tmp_path / "rec2"), "--pitch", "90", "--quiet"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "pitch = 90.0 (--pitch)" in done.stderr
    help_text = subprocess.run([*cli, "--help"], capture_output=True, text=True, timeout=60).stdout
    assert all(f"  {name:<8} {f.description}" in help_text for name, f in FAMILIES.items())
    with pytest.raises(InputError, match="rate a whole multiple of fps"):
        sim.simulate(tmp_path / "rec3", fps=7.0, rate=50.0)
    with pytest.raises(InputError, match="seed = -1"):
        sim.simulate(tmp_path / "rec3", seed=-1)


# --- park is what it was -------------------------------------------------------------


def digest(root: Path) -> str:
    """One hash over every file's path and bytes, but classes.yaml (new since main's commit 5cf7587)."""
    lines = [f"{hashlib.sha256(p.read_bytes()).hexdigest()} {p.relative_to(root).as_posix()}"
             for p in sorted(root.rglob("*")) if p.is_file() and p.name != "classes.yaml"]
    return hashlib.sha256("\n".join(lines).encode()).hexdigest()


def test_park_writes_the_same_bytes_as_before_the_world_families(tmp_path):
    # computed from `wvn sim OUT --seed 5 --duration 2 --size 48x36 --heldout 2 --rear-camera` at main's 5cf7587
    out = sim.simulate(tmp_path / "park", seed=5, duration=2.0, size=(48, 36), heldout=2, rear="infer")
    assert sum(1 for p in out.rglob("*.png")) == 86
    assert digest(out) == "76f695573bcfe73e089cc54971dac6c56af6ac69ce0864fa7571a803ea249468"


# --- the world families --------------------------------------------------------------

NEW_WORLDS = ["photo", "forest", "meadow"]


@pytest.fixture(scope="module", params=NEW_WORLDS)
def family_recording(request, tmp_path_factory):
    """A short recording of each new family with enough held-out views to show every one of its classes."""
    out = sim.simulate(tmp_path_factory.mktemp(request.param) / "rec", world=request.param, seed=1, duration=8.0,
                       size=(96, 72), fps=1.0, heldout=8)
    return request.param, out


def test_each_family_shows_all_its_classes_in_the_heldout_views_labelled_as_the_class_table_says(family_recording):
    world, out = family_recording
    kind = FAMILIES[world]
    table = yaml.safe_load((out / "heldout/classes.yaml").read_text())
    assert table["world"] == world and read_classes(out / "heldout") == table["classes"]
    assert sorted(table["classes"]) == sorted(kind.classes)
    for c, spec in table["classes"].items():
        assert spec["name"] == sim.CLASS_NAMES[c] and spec["label"] == EXPECTED_LABEL[c]
        assert spec["role"] == ("obstacle" if c in kind.obstacles else "sky" if c == sim.SKY else
                                "low_traction" if EXPECTED_LABEL[c] == 0 else "ground")
        assert spec.get("traction") == kind.traction.get(c)
    seen, facing_low = set(), 0
    for path in sorted((out / "heldout/classes").glob("*.png")):
        classes = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        label = cv2.imread(str(out / "heldout/labels" / path.name), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(label, LABEL_OF[classes])
        assert (label == 0).mean() >= 0.03 and (label == 255).mean() >= 0.15
        seen |= set(np.unique(classes).tolist())
        facing_low += np.isin(classes, kind.low_traction).mean() > 0.005
    assert seen == set(kind.classes)  # every class of the family, and none of another
    assert facing_low >= 4  # every other view faces the low-traction ground
    rec = Recording(out)
    for frame in rec.frames("front"):  # the drive's own frames: labels of this family's classes only
        assert set(np.unique(rec.label_for("front", frame.t))) <= {0, 127, 255}


@pytest.mark.parametrize("world", list(FAMILIES))
def test_the_traction_of_each_ground_class_shows_in_the_drive_and_the_low_traction_ground_is_crossed_once(world):
    kind = FAMILIES[world]
    scene = sim.make_world(3, 60.0, world)
    states = sim.drive(scene, 60.0, 50.0, 1.0, np.random.default_rng(0))
    under = scene.terrain(states[:, 1:3])
    settled = np.convolve(np.diff(np.r_[under[0], under]) != 0, np.ones(25), "full")[: len(under)] == 0  # 0.5 s on it
    moving = settled & (states[:, 7] > 0.95)  # commanded at full speed
    for c, traction in kind.traction.items():
        on = moving & (under == c)
        assert on.sum() >= 50, f"{world}: the drive spends under 1 s on {sim.CLASS_NAMES[c]}"
        assert abs(np.median(states[on, 4] / states[on, 7]) - traction) < 0.03
    low = np.isin(under, kind.low_traction)
    assert np.count_nonzero(np.diff(low.astype(int)) == 1) == 1  # one crossing
    assert set(np.unique(under)) == set(kind.traction)  # never on an obstacle's class
    firm = min(v for c, v in kind.traction.items() if c not in kind.low_traction)
    assert max(kind.traction[c] for c in kind.low_traction) < 0.25 < 0.8 <= firm


@pytest.mark.parametrize("world", NEW_WORLDS)
def test_each_family_is_deterministic_per_seed(tmp_path, world):
    def files(root):
        return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    kw = dict(world=world, duration=1.0, size=(48, 36), heldout=2)
    a = files(sim.simulate(tmp_path / "a", seed=5, **kw))
    assert a == files(sim.simulate(tmp_path / "b", seed=5, **kw)) and len(a) > 25
    c = files(sim.simulate(tmp_path / "c", seed=6, **kw))
    assert c[Path("heldout/images/0000.png")] != a[Path("heldout/images/0000.png")]
    assert not np.allclose(sim.make_world(5, 30.0, world).route, sim.make_world(6, 30.0, world).route)


def test_the_photo_world_is_textured_only_by_tiles_cut_from_the_shipped_photographs():
    tiles = sim.photo_textures(ASSETS)
    for name, tile in tiles.items():  # the package data is what the photographs give
        shipped = cv2.cvtColor(cv2.imread(str(sim.TEXTURES / f"{name}.png")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(shipped, tile)
        assert tile.shape == (256, 256, 3)
        _, _, _, width, height = sim.PHOTO_CROPS[name]
        for axis, extent in ((0, height), (1, width)):  # it wraps: the last row (column) leads on to the first as
            texels = np.moveaxis(tile.astype(float), axis, 0)  # the photograph's neighbouring pixels do (raw: >= 1.8 x)
            step = math.ceil(256 / extent)  # tile texels per photograph pixel, where the crop was enlarged
            assert np.abs(texels[0] - texels[-1]).mean() < 1.5 * np.abs(texels[step:] - texels[:-step]).mean()
    assert (sim.TEXTURES / "SOURCE.md").is_file() and (sim.TEXTURES / "LICENSE").is_file()
    materials = sim.materials("photo")
    level0 = {c: m.atlas[1:257, 1:257] for c, m in materials.items()}
    for c, name in ((sim.IVY, "ivy"), (sim.PATH, "path"), (sim.TRUNK, "bark"), (sim.BRUSHWOOD, "brushwood")):
        np.testing.assert_array_equal(level0[c], tiles[name])
    path = tiles["path"].astype(float)
    assert level0[sim.MUD].mean() < 0.7 * path.mean()  # mud: the path, darker and blurred
    assert np.abs(np.diff(level0[sim.MUD], axis=1)).mean() < 0.2 * np.abs(np.diff(path, axis=1)).mean()


def test_forest_sun_flecks_are_hard_edged_and_lie_on_the_world_not_on_the_camera():
    world = sim.make_world(2, 30.0, "forest")
    world = dataclasses.replace(world, light=dataclasses.replace(world.light, haze=1e9))  # no haze between
    no_canopy = dataclasses.replace(world, light=dataclasses.replace(world.light, sunlit=None, ambient=sim.AMBIENT,
                                                                     direct=sim.DIFFUSE))
    camera = sim.front_camera(160, 120)
    x, y, heading = world.route[200]
    ahead = np.c_[np.array([x, y]) + np.linspace(2.0, 4.0, 41)[:, None] * [math.cos(heading), math.sin(heading)], np.zeros(41)]
    light = world.light.relight(ahead, np.full(41, sim.SUN[2]), 0.0)
    assert light.max() > 1.0 and light.min() < 0.5
    sun, shade = (np.flatnonzero(np.convolve(light == v, np.ones(7), "same") == 7)[0] for v in (light.max(), light.min()))
    for point, expected in ((ahead[sun], light.max()), (ahead[shade], light.min())):  # 15 cm inside a fleck, a shadow
        for back, turn in ((0.0, 0.0), (1.5, 0.3)):  # two cameras, the second farther back and turned
            T = sim.base_pose(x - back * math.cos(heading), y - back * math.sin(heading), heading + turn) @ camera.T_base_camera
            row, col = project(camera, T, point)
            lit, plain = (float(sim.render(w, camera, T)[0][row, col, 2]) for w in (world, no_canopy))  # blue: unclipped
            assert lit / plain == pytest.approx(expected, rel=0.05)
    # along a ground line, light is shade or sun, the steps between them under 15 cm wide (a real penumbra of leaves
    # 20 m up: 0.5 degrees of sun x 20 m = 17 cm)
    line = np.c_[x + np.arange(0, 30, 0.01), np.full(3000, y), np.zeros(3000)]
    light = world.light.relight(line, np.full(3000, sim.SUN[2]), 0.0)
    shade, sun = light.min(), light.max()
    assert sun > 3 * shade
    between = (light > shade + 0.1 * (sun - shade)) & (light < sun - 0.1 * (sun - shade))
    assert 0.1 < (light > (shade + sun) / 2).mean() < 0.6 and between.mean() < 0.1
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, between.astype(int), 0]) != 0))[::2]
    assert runs.max() <= 15


def test_meadow_light_changes_along_the_drive_and_bushes_share_the_tall_grass_colour():
    world = sim.make_world(4, 60.0, "meadow")
    camera = sim.front_camera(160, 120)
    x, y, heading = world.route[400]
    T = sim.base_pose(x, y, heading + 1.2) @ camera.T_base_camera  # looking across the meadow
    views = [sim.render(world, camera, T, t=t) for t in (0.0, 15.0, 30.0, 45.0)]
    for _, _, cls in views[1:]:
        np.testing.assert_array_equal(cls, views[0][2])  # the same view ...
    ground = views[0][2] != sim.SKY
    brightness = [image[ground].mean() for image, _, _ in views]
    assert max(brightness) > 1.1 * min(brightness)  # ... lit differently as time goes on
    shadows = np.array([world.light.relight(np.c_[np.linspace(0, 150, 600), np.zeros(600), np.zeros(600)],
                                            np.full(600, sim.SUN[2]), t) for t in (0.0, 10.0)])
    shadows /= [[world.light.overall(0.0)], [world.light.overall(10.0)]]
    assert shadows.max() > 1.5 * shadows.min() and np.abs(shadows[0] - shadows[1]).max() > 0.2  # the clouds drift
    image, _, cls = views[0]
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(float)
    bush, tall = cls == sim.BUSH, cls == sim.TALL_GRASS
    assert bush.mean() > 0.01 and tall.mean() > 0.2
    assert abs(hsv[bush, 0].mean() - hsv[tall, 0].mean()) < 6  # OpenCV hue, 0..180: the same yellow-green


# --- camera options ------------------------------------------------------------------


def test_camera_options_are_written_as_K_and_T_base_camera(tmp_path):
    out = sim.simulate(tmp_path / "rec", world="meadow", duration=0.4, size=(64, 48), focal=(70.0, 80.0),
                       camera_height=1.1, pitch=-5.0, fps=5.0, heldout=0)
    meta = yaml.safe_load((out / "recording.yaml").read_text())["cameras"]["front"]
    assert meta["K"] == [70.0, 0.0, 31.5, 0.0, 80.0, 23.5, 0.0, 0.0, 1.0]
    T = Recording(out).cameras["front"].T_base_camera
    np.testing.assert_allclose(T.translation, [0.3, 0.0, 1.1])
    p = math.radians(-5.0)
    np.testing.assert_allclose(T.rotation[:, 2], [math.cos(p), 0.0, -math.sin(p)], atol=1e-12)  # optical z: 5 deg up
    np.testing.assert_allclose(T.rotation[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # optical x: right
    assert Recording(out).frame_count("front") == 2


@pytest.mark.parametrize("options, message", [
    ({"focal": -100.0}, r"focal = -100.0 \(--focal\): expected a focal length > 0"),
    ({"focal": (100.0, 0.0)}, r"focal = \(100.0, 0.0\) \(--focal\)"),
    ({"pitch": 90.0}, r"pitch = 90.0 \(--pitch\): expected degrees down from level, between -90 and 90"),
    ({"pitch": -120.0}, r"pitch = -120.0 \(--pitch\)"),
    ({"camera_height": 0.0}, r"camera_height = 0.0 \(--camera-height\): expected metres above the ground, > 0"),
    ({"world": "jungle"}, r"world = 'jungle' \(--world\): no such world family; expected one of park, photo, forest, meadow"),
])
def test_bad_world_and_camera_options_are_refused_by_name(tmp_path, options, message):
    with pytest.raises(InputError, match=message):
        sim.simulate(tmp_path / "rec", duration=1.0, **options)
    assert not (tmp_path / "rec").exists()


def test_a_progress_bar_counts_the_frames_and_held_out_views_only_when_asked(tmp_path, capfd):
    sim.simulate(tmp_path / "quiet", duration=0.4, size=(48, 36), fps=5.0, heldout=1)
    assert capfd.readouterr().err == ""
    sim.simulate(tmp_path / "bar", duration=0.4, size=(48, 36), fps=5.0, heldout=1, progress=True)
    err = capfd.readouterr().err
    assert "sim park:   0%|" in err and "0/3" in err  # of two frames and a held-out view


def test_a_missing_or_foreign_class_table_is_refused_naming_the_file(tmp_path):
    with pytest.raises(InputError, match=r"classes.yaml: not a class table written by wvn sim"):
        read_classes(tmp_path)
    (tmp_path / "classes.yaml").write_text("world: park\n")
    with pytest.raises(InputError, match=rf"{tmp_path}/classes.yaml: not a class table .*'classes'"):
        read_classes(tmp_path)
