"""A tiny known scene, rendered by the tests themselves (independent of wvn's simulator).

A flat ground (z = 0) with a grey gravel strip |y| < 0.6 m along x, green grass
elsewhere, and a red wall (the plane y = +2.2 m, 0 <= z <= 2 m) beside the strip. A
robot walks along the strip at 1 m/s with its command tracked perfectly; an optional
stretch [x0, x1] where it is stuck (measured velocity 0 under a 1 m/s command).
"""

from __future__ import annotations

import math

import numpy as np

from wvn_plugins.core.geometry import Pose
from wvn_plugins.data.recording import RecordingWriter, RobotInfo
from wvn_plugins.core.types import CameraInfo, RobotState

WIDTH, HEIGHT = 128, 96
PATH_HALF_WIDTH, WALL_Y = 0.6, 2.2
GRAVEL, GRASS, WALL, SKY = 0, 1, 2, 3


def camera() -> CameraInfo:
    f = 0.8 * WIDTH
    K = np.array([[f, 0, WIDTH / 2], [0, f, HEIGHT / 2], [0, 0, 1.0]])
    pitch = math.radians(20)  # looking down
    # optical frame: z forward, x right, y down; base: x forward, y left, z up
    R_base_optical = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    c, s = math.cos(pitch), math.sin(pitch)
    R_pitch = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # rotate about base y: nose down
    m = np.eye(4)
    m[:3, :3] = R_pitch @ R_base_optical
    m[:3, 3] = (0.3, 0.0, 0.6)
    return CameraInfo("front", WIDTH, HEIGHT, K, Pose(m))


def render(cam: CameraInfo, T_world_base: Pose, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(image, class map) by ray casting; textures are fixed noise patterns in world coordinates."""
    T = T_world_base @ cam.T_base_camera
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    rays = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(u)], -1)
    d = rays @ T.rotation.T
    o = T.translation
    classes = np.full((HEIGHT, WIDTH), SKY)
    depth = np.full((HEIGHT, WIDTH), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(d[..., 2] < -1e-6, -o[2] / d[..., 2], np.inf)
        t_wall = np.where(np.abs(d[..., 1]) > 1e-6, (WALL_Y - o[1]) / d[..., 1], np.inf)
    t_wall = np.where(t_wall > 0, t_wall, np.inf)
    z_wall = o[2] + t_wall * d[..., 2]
    t_wall = np.where((z_wall >= 0) & (z_wall <= 2.0), t_wall, np.inf)
    ground = t_ground < t_wall
    xy = o[:2] + t_ground[..., None] * d[..., :2]
    classes[ground] = np.where(np.abs(xy[..., 1]) < PATH_HALF_WIDTH, GRAVEL, GRASS)[ground]
    wall = np.isfinite(t_wall) & ~ground
    classes[wall] = WALL
    depth[ground], depth[wall] = t_ground[ground], t_wall[wall]
    # texture: a world-fixed checker of ~5 cm cells with per-class colours and noise
    surface = np.where(ground[..., None], xy, np.stack([o[0] + t_wall * d[..., 0], z_wall], -1))
    cell = np.floor(np.nan_to_num(surface, nan=0.0, posinf=0.0, neginf=0.0) / 0.05)
    pattern = ((cell[..., 0] * 7 + cell[..., 1] * 13) % 5 / 5.0)[..., None]
    colours = {GRAVEL: (150, 145, 135), GRASS: (60, 130, 40), WALL: (170, 50, 40), SKY: (170, 200, 235)}
    image = np.zeros((HEIGHT, WIDTH, 3))
    for k, rgb in colours.items():
        image[classes == k] = rgb
    textured = classes != SKY
    image[textured] += (pattern[textured] - 0.5) * 60
    image += rng.normal(0, 3, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8), classes


def write_walk(path, *, length: float = 8.0, stuck: tuple[float, float] | None = None, rate: float = 50.0,
               fps: float = 10.0, seed: int = 0, t0: float = 0.0) -> dict:
    """Write the walk as a recording, its first stamp `t0` (a converted bag's are ~1.7e9); returns what the
    test needs to know about it."""
    cam = camera()
    rng = np.random.default_rng(seed)
    label_of = {GRAVEL: 255, GRASS: 127, WALL: 0, SKY: 127}  # grass never walked: ignored
    with RecordingWriter(path, robot=RobotInfo(0.6, 0.8), cameras=[cam]) as writer:
        t, x, k = t0, 0.0, 0
        while x < length:
            v = 0.1 if stuck and stuck[0] <= x < stuck[1] else 1.0  # stuck: creeps under a 1 m/s command
            pose = Pose.from_xyz_quat((x, 0.0, 0.0), (0, 0, 0, 1))
            writer.add_state(RobotState(t=t, T_world_base=pose, v=(v, 0.0), cmd=(1.0, 0.0)))
            if k % round(rate / fps) == 0:
                image, classes = render(cam, pose, rng)
                writer.add_frame("front", t, image)
                writer.add_label("front", t, np.vectorize(label_of.get)(classes).astype(np.uint8))
            x += v / rate
            t += 1 / rate
            k += 1
    return {"camera": cam, "duration": t - t0}
