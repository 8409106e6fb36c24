"""A photo-textured outdoor scene seen from a driving robot, with ground truth (docs/recordings.md).

The world is a ground plane whose terrain comes from smooth fields on a 10 cm grid (read
bilinearly, so class edges stay smooth at any distance) and is textured with
scikit-image's photographs tiled in world coordinates, mip-mapped so that far terrain
keeps its mean colour without aliasing. Tree trunks (vertical cylinders), bushes
(ellipsoids) and walls (boxes) are ray-cast per pixel with a depth test, sky above the
horizon. An operator drives a pure-pursuit demonstration along a curved trail that runs
over gravel, grass, tall grass and once across mud; the measured velocity is the command
times the terrain's traction plus noise, and the pose integrates it.

`simulate(out, seed=...)` writes a recording with a label image per frame and a held-out
folder of labelled views from poses off the demonstration. Same seed, same bytes.
"""

from __future__ import annotations

import functools
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter
from scipy.spatial import cKDTree
from skimage import data as photos

from ..core.errors import InputError
from ..core.geometry import Pose
from .recording import LABEL_IGNORE, LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, RecordingWriter
from ..core.types import CameraInfo, RobotInfo, RobotState

GRASS, TALL_GRASS, PATH, MUD, TRUNK, BUSH, WALL, SKY = range(8)
CLASS_NAMES = ("grass", "tall_grass", "path", "mud", "trunk", "bush", "wall", "sky")
LABELS = np.array([LABEL_TRAVERSABLE] * 3 + [LABEL_UNTRAVERSABLE] * 4 + [LABEL_IGNORE], np.uint8)
TRACTION = np.array([1.0, 0.9, 1.0, 0.15])  # per ground class: measured / commanded velocity

GRID = 0.1  # metres per terrain-field cell
ROUTE_STEP = 0.05  # metres between route samples
HALF_WIDTH = 0.75  # of the gravel path, m
MARGIN = 14.0  # world beyond the route, m
LOOKAHEAD = 1.2  # pure-pursuit lookahead, m
MUD_VIEW = 8.0  # held-out views facing mud face a patch at most this far, m
SUN = np.array([0.45, 0.38, 0.81]) / np.linalg.norm([0.45, 0.38, 0.81])
AMBIENT, DIFFUSE = 0.55, 0.45
HORIZON, ZENITH, CLOUD = np.array([196.0, 208, 220]), np.array([92.0, 138, 204]), np.array([236.0, 238, 242])
HAZE = 120.0  # metres at which 63 % of a colour is haze
VIEW_DISTANCE = 250.0  # metres: obstacles farther away are lost in haze (87 %) and under a pixel wide
ROBOT = RobotInfo(footprint_width=0.4, footprint_length=0.8, base_height=0.0)


@dataclass(frozen=True, eq=False)
class Material:
    """A tileable texture's mip levels side by side in one atlas, each inside a one-texel wrapped border."""

    atlas: np.ndarray  # float32 RGB
    sizes: np.ndarray  # side of each level, texels: S, S/2, ..., 4
    columns: np.ndarray  # atlas column of each level's first texel
    period: tuple[float, float]  # metres one tile spans along u (columns) and v (rows)


@dataclass(frozen=True, eq=False)
class World:
    """Terrain fields, obstacles and the demonstration route; build one with `make_world`."""

    origin: np.ndarray  # world xy of field cell (0, 0)
    fields: np.ndarray  # H x W x 4 float32: path, tall grass, mud (> 0 inside), brightness variation
    route: np.ndarray  # N x 3: x, y, heading, every ROUTE_STEP metres
    trunks: np.ndarray  # N x 5: x, y, radius, height, tint
    bushes: np.ndarray  # N x 6: x, y, z, radius xy, radius z, tint
    walls: np.ndarray  # N x 7: x, y, yaw, length, thickness, height, tint
    mud: np.ndarray  # N x 2: centres of the mud patches

    def sample(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear field values (N x 4) at world points (N x 2); beyond the grid the border repeats."""
        cells = (np.asarray(xy, np.float64) - self.origin) / GRID
        return _remap(self.fields, cells[:, 0], cells[:, 1], cv2.BORDER_REPLICATE)

    def terrain(self, xy: np.ndarray) -> np.ndarray:
        """Ground class (GRASS, TALL_GRASS, PATH or MUD) at world points (N x 2)."""
        return _classify(self.sample(xy))


def make_world(seed: int, length: float) -> World:
    """A world with a route of `length` metres; the terrain along it is scheduled for a drive of that length."""
    rng = np.random.default_rng(seed)
    route = _route(rng, length + 10.0)  # the operator looks ahead beyond the last pose
    reach = (len(route) - 1) * ROUTE_STEP  # scenery spreads along all of it
    tree = cKDTree(route[:, :2])
    origin = route[:, :2].min(0) - MARGIN
    shape = tuple(np.ceil((route[:, :2].max(0) + MARGIN - origin) / GRID).astype(int)[::-1])
    # distance to the route and arc length of its nearest point, for every cell (to within half a cell)
    on_route = np.ones(shape, bool)
    col, row = np.round((route[:, :2] - origin) / GRID).astype(int).T
    on_route[row, col] = False
    arc = np.zeros(shape)
    arc[row, col] = np.arange(len(route)) * ROUTE_STEP
    dist, (near_row, near_col) = distance_transform_edt(on_route, sampling=GRID, return_indices=True)
    s = arc[near_row, near_col]

    def window(centre, half):  # 1 within `half` metres of route position `centre`, smooth 1 m edges
        x = np.clip(half + 1.0 - np.abs(s - centre), 0.0, 1.0)
        return x * x * (3 - 2 * x)

    def noise(sigma_m):
        field = gaussian_filter(rng.standard_normal(shape), sigma_m / GRID, mode="nearest")
        return (field / field.std()).astype(np.float32)

    # the trail: gravel, then a stretch over grass, gravel with the mud crossing, tall grass, gravel
    s_grass, s_mud, s_tall = (f * length * rng.uniform(0.9, 1.1) for f in (0.17, 0.35, 0.62))
    half_gap = float(np.clip(0.05 * length, 1.0, 3.0))
    gap_grass, gap_tall = window(s_grass, half_gap), window(s_tall, half_gap)
    path = HALF_WIDTH - 1.35 * np.maximum(gap_grass, gap_tall) - dist + 0.1 * noise(0.3)
    near = np.clip(1.0 - (dist - 2.0) / 2.0, 0.0, 1.0)
    tall = noise(2.5) - 0.35 + 3.0 * (gap_tall - gap_grass) * near

    patches = [_mud_on_route(route, s_mud)]
    for _ in range(rng.integers(3, 6)):  # beside the trail, close but never under the footprint
        s_side = rng.uniform(3.0, reach)
        if abs(s_side - s_mud) > 4.0:
            b = rng.uniform(0.5, 1.0)
            patches.append(_beside(route, s_side, rng.choice([-1, 1]) * (0.55 + b), rng.uniform(0.6, 1.3), b))
    for _ in range(rng.integers(2, 4)):  # out in the meadow
        size = rng.uniform(0.8, 2.0)
        patches.append(_beside(route, rng.uniform(0, reach), rng.choice([-1, 1]) * rng.uniform(3.5, 8.0),
                               size, size * rng.uniform(0.5, 1.0)))
    mud = np.full(shape, -1.0, np.float32)
    for cx, cy, a, b, yaw in patches:  # 1 - elliptic distance, over the patch's own window of cells
        extent = 2 * max(a, b)  # beyond it 1 - distance <= -1, the background
        c0, r0 = np.maximum((np.array([cx, cy]) - extent - origin) // GRID, 0).astype(int)
        c1, r1 = np.minimum((np.array([cx, cy]) + extent - origin) // GRID + 1, shape[::-1]).astype(int)
        rows, cols = slice(r0, max(r1, r0)), slice(c0, max(c1, c0))
        r, c = np.mgrid[rows, cols]
        dx, dy = origin[0] + c * GRID - cx, origin[1] + r * GRID - cy
        along, across = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
        mud[rows, cols] = np.maximum(mud[rows, cols], 1.0 - np.hypot(along / a, across / b))
    mud += 0.15 * noise(0.25)
    shade = 0.7 * noise(1.5) + 0.3 * noise(0.3)
    fields = np.stack([path, tall, mud, shade], -1).astype(np.float32)

    trunks, bushes, walls = _place_obstacles(rng, route, tree, reach)
    return World(origin=origin, fields=fields, route=route, trunks=trunks, bushes=bushes, walls=walls,
                 mud=np.array([p[:2] for p in patches]))


def _route(rng, length: float) -> np.ndarray:
    """A smooth curve from the origin along +x: heading is a sum of three slow sinusoids of arc length."""
    s = np.arange(0.0, length + ROUTE_STEP, ROUTE_STEP)
    amp, lam, phase = rng.uniform(0.12, 0.25, 3), rng.uniform(15.0, 40.0, 3), rng.uniform(0, 2 * np.pi, 3)
    heading = (amp[:, None] * np.sin(2 * np.pi * s / lam[:, None] + phase[:, None])).sum(0)
    heading -= heading[0]
    steps = np.stack([np.cos(heading), np.sin(heading)], -1) * ROUTE_STEP
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, 0)[:-1]])
    return np.column_stack([xy, heading])


def _at(route, s: float, offset: float = 0.0) -> tuple[float, float, float]:
    """x, y and the route's heading `offset` metres left of the route at arc length s."""
    x, y, h = route[min(int(s / ROUTE_STEP), len(route) - 1)]
    return x - offset * math.sin(h), y + offset * math.cos(h), h


def _beside(route, s: float, offset: float, a: float, b: float) -> tuple:
    """A mud ellipse: centre x, y `offset` metres left of the route at s, semi-axes a along and b across, yaw."""
    x, y, h = _at(route, s, offset)
    return x, y, a, b, h


def _mud_on_route(route, s: float) -> tuple:
    return _beside(route, s, 0.0, 0.6, 1.4)  # ~1.2 m long across the whole trail


def _place_obstacles(rng, route, tree, reach: float):
    """Trunks, bushes and a wall off the trail, spread along it so the demonstration sees them."""
    placed: list[tuple[float, float, float]] = []  # x, y, radius of everything so far

    def free(x, y, r, clearance):
        if tree.query([x, y])[0] < clearance + r:
            return False
        return all(math.hypot(x - px, y - py) > r + pr + 0.5 for px, py, pr in placed)

    def spot(lo, hi):
        s = rng.uniform(0.0, reach)
        return _at(route, s, rng.choice([-1, 1]) * rng.uniform(lo, hi))[:2]

    trunks, bushes = [], []
    for _ in range(int(0.6 * reach)):
        (x, y), r, h = spot(2.0, 11.0), rng.uniform(0.08, 0.3), rng.uniform(4.0, 9.0)
        if free(x, y, r, 1.6):
            placed.append((x, y, r))
            trunks.append((x, y, r, h, rng.uniform(0.8, 1.2)))
    for _ in range(int(0.7 * reach)):
        (x, y), r = spot(1.5, 9.0), rng.uniform(0.35, 0.9)
        rz = r * rng.uniform(0.6, 0.9)
        if free(x, y, r, 1.2):
            placed.append((x, y, r))
            bushes.append((x, y, rz * rng.uniform(0.3, 0.6), r, rz, rng.uniform(0.8, 1.2)))
    walls = []
    for _ in range(20):  # one wall parallel to the trail, where it fits
        s, side = rng.uniform(0.4, 0.6) * reach, rng.choice([-1, 1])
        wall_len = rng.uniform(4.0, 7.0)
        x, y, yaw = _at(route, s, side * rng.uniform(2.5, 3.5))
        ends = np.array([[x + k * math.cos(yaw), y + k * math.sin(yaw)] for k in np.linspace(-wall_len / 2, wall_len / 2, 9)])
        if tree.query(ends)[0].min() > 1.8 and all(free(ex, ey, 0.15, 0.0) for ex, ey in ends):
            walls.append((x, y, yaw, wall_len, 0.3, rng.uniform(1.0, 1.8), rng.uniform(0.85, 1.15)))
            break
    return (np.array(trunks).reshape(-1, 5), np.array(bushes).reshape(-1, 6), np.array(walls).reshape(-1, 7))


def _classify(fields: np.ndarray) -> np.ndarray:
    cls = np.full(len(fields), GRASS, np.int8)
    cls[fields[:, 1] > 0] = TALL_GRASS
    cls[fields[:, 0] > 0] = PATH
    cls[fields[:, 2] > 0] = MUD
    return cls


# --- textures ------------------------------------------------------------------------


@functools.cache
def materials() -> dict[int, Material]:
    """One material per class but sky, coloured from scikit-image's grass, gravel and brick photographs."""
    grass, gravel, brick = (_normalised(_seamless(img.astype(np.float64))) for img in
                            (photos.grass(), photos.gravel(), photos.brick()))
    bark = _normalised(_seamless(cv2.resize(photos.gravel()[:128].astype(np.float64), (512, 512))))  # stretched up
    smooth = _normalised(gaussian_filter(gravel, 5.0, mode="wrap"))
    puddles = gaussian_filter(np.random.default_rng(7).standard_normal((512, 512)), 30.0, mode="wrap")
    wet = np.clip((puddles / puddles.std() - 0.9) / 0.6, 0.0, 1.0)[..., None]
    mud = _colour(smooth, (96, 78, 60), 0.5) * (1 - 0.6 * wet) + np.float32(0.6) * wet * np.array([122, 120, 118], np.float32)
    return {
        GRASS: _material(_colour(grass, (82, 124, 58), 1.0), 0.45),
        TALL_GRASS: _material(_colour(grass.T, (120, 128, 66), 1.5), 1.0),
        PATH: _material(_colour(gravel, (158, 148, 130), 1.0), 0.7),
        MUD: _material(mud.astype(np.float32), 1.6),
        TRUNK: _material(_colour(bark, (84, 70, 58), 1.1), 0.5, 2.0),
        BUSH: _material(_colour(grass, (46, 84, 42), 1.3), 0.35),
        WALL: _material(_colour(brick.T, (152, 90, 72), 0.9), 1.4),
    }


def _seamless(tex: np.ndarray) -> np.ndarray:
    """Zero-mean tileable texture: four half-period shifts blended so that every seam gets weight 0."""
    n = tex.shape[0]
    w = np.sin(np.pi * (np.arange(n) + 0.5) / n) ** 2
    tex = tex - tex.mean()
    out, norm = np.zeros_like(tex), np.zeros_like(tex)
    for sy, wy in ((0, w), (n // 2, 1 - w)):
        for sx, wx in ((0, w), (n // 2, 1 - w)):
            weight = np.outer(wy, wx)
            out += weight * np.roll(tex, (sy, sx), (0, 1))
            norm += weight**2
    return out / np.sqrt(norm)  # keep the variance where independent copies are averaged


def _normalised(tex: np.ndarray) -> np.ndarray:
    return ((tex - tex.mean()) / tex.std()).astype(np.float32)


def _colour(tex: np.ndarray, rgb, contrast: float) -> np.ndarray:
    gain = np.clip(1.0 + 0.25 * contrast * tex, 0.15, 2.5)
    return (gain[..., None] * np.float32(rgb)).astype(np.float32)


def _material(colour: np.ndarray, period_u: float, period_v: float | None = None) -> Material:
    levels = [colour]
    while levels[-1].shape[0] > 4:  # box-filter mip levels wrap exactly on a tileable texture
        c = levels[-1]
        levels.append(c.reshape(c.shape[0] // 2, 2, c.shape[1] // 2, 2, 3).mean((1, 3)))
    padded = [np.pad(level, ((1, 1), (1, 1), (0, 0)), mode="wrap") for level in levels]
    atlas = np.zeros((padded[0].shape[0], sum(p.shape[1] for p in padded), 3), np.float32)
    columns = np.cumsum([0] + [p.shape[1] for p in padded[:-1]])
    for column, p in zip(columns, padded):
        atlas[: p.shape[0], column : column + p.shape[1]] = p
    sizes = np.array([level.shape[0] for level in levels])
    return Material(atlas, sizes, columns + 1, (period_u, period_v or period_u))


@functools.cache
def _clouds() -> np.ndarray:
    field = gaussian_filter(np.random.default_rng(11).standard_normal((256, 256)), 12.0, mode="wrap")
    return np.clip((field / field.std() - 0.2) / 1.2, 0.0, 1.0).astype(np.float32)[..., None]


def _remap(src: np.ndarray, x: np.ndarray, y: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples of `src` at pixel coordinates (x, y); cv2.remap limits each side to < 32767."""
    n = len(x)
    width = 1024
    pad = -n % width
    mx = np.concatenate([x, np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    my = np.concatenate([y, np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape(-1, *src.shape[2:])[:n]


def _texture(material: Material, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Trilinear mip-mapped colour at texture coordinates (u, v) in metres, footprint in metres per pixel."""
    texel = math.sqrt(material.period[0] * material.period[1]) / material.sizes[0]
    level = np.clip(np.log2(np.maximum(footprint / texel, 1e-6)), 0, len(material.sizes) - 1)
    low = np.floor(level).astype(int)
    high = np.minimum(low + 1, len(material.sizes) - 1)
    fu, fv = np.mod(u / material.period[0], 1.0), np.mod(v / material.period[1], 1.0)

    def at(lvl):
        size = material.sizes[lvl]
        return _remap(material.atlas, material.columns[lvl] + fu * size - 0.5, 1 + fv * size - 0.5, cv2.BORDER_REPLICATE)

    mix = (level - low)[:, None]
    return at(low) * (1 - mix) + at(high) * mix


# --- rendering -----------------------------------------------------------------------


def render(world: World, camera: CameraInfo, T_world_camera: Pose, rng: np.random.Generator | None = None):
    """Ray-cast one view: (RGB uint8 H x W x 3, label uint8 H x W, class id int8 H x W).

    `rng` adds sensor noise; without it the image is noise-free.
    """
    h, w = camera.height, camera.width
    d = _rotate(_rays(camera.K.tobytes(), w, h), T_world_camera.rotation)
    o = T_world_camera.translation
    n = h * w
    depth = np.full(n, np.inf)
    cls: np.ndarray = np.full(n, SKY, np.int8)
    tex_u, tex_v = np.zeros(n), np.zeros(n)
    shade, incidence = np.ones(n), np.ones(n)  # brightness; |cos| of the angle between ray and surface normal

    down = d[:, 2] < -1e-9
    t = -o[2] / d[down, 2]
    hit = o + t[:, None] * d[down]
    fields = world.sample(hit[:, :2])
    depth[down], cls[down] = t, _classify(fields)
    tex_u[down], tex_v[down] = hit[:, 0], hit[:, 1]
    shade[down] = 1.0 + 0.12 * fields[:, 3]  # the ground is lit as in the reference (SUN[2])
    incidence[down] = -d[down, 2]

    T_camera_world = T_world_camera.inverse()
    for kind, rows, hit_fn in ((TRUNK, world.trunks, _hit_trunk), (BUSH, world.bushes, _hit_bush),
                               (WALL, world.walls, _hit_wall)):
        for obj in rows[_in_view(kind, rows, T_camera_world, camera)]:
            idx = _screen_box(_corners(kind, obj), T_camera_world, camera)
            if idx is None:
                continue
            with np.errstate(invalid="ignore", divide="ignore"):  # rays that miss carry inf / nan
                t, normal, tu, tv = hit_fn(o, d[idx], obj)
            closer = t < depth[idx]
            sel, normal = idx[closer], normal[closer]
            depth[sel], cls[sel], tex_u[sel], tex_v[sel] = t[closer], kind, tu[closer], tv[closer]
            incidence[sel] = np.abs((d[sel] * normal).sum(1))
            lit = AMBIENT + DIFFUSE * np.maximum(_rotate(normal, SUN[None])[:, 0], 0.0)
            shade[sel] = obj[-1] * lit / (AMBIENT + DIFFUSE * SUN[2])

    footprint = depth / (math.sqrt(camera.K[0, 0] * camera.K[1, 1]) * np.sqrt(np.maximum(incidence, 0.05)))
    colour = np.zeros((n, 3), np.float32)
    for kind, material in materials().items():
        sel = np.flatnonzero(cls == kind)
        if len(sel):
            colour[sel] = _texture(material, tex_u[sel], tex_v[sel], footprint[sel])
    haze = (1.0 - np.exp(-depth / HAZE))[:, None]
    colour = colour * shade[:, None] * (1 - haze) + haze * HORIZON

    sky = cls == SKY
    if sky.any():
        up = np.clip(d[sky, 2], 0.0, 1.0)
        gradient = HORIZON + (ZENITH - HORIZON) * np.sqrt(up)[:, None]
        reach = 500.0 / np.maximum(up, 0.02)  # clouds on a plane 500 m up
        cloud = _remap(_clouds(), (o[0] + reach * d[sky, 0]) / 15.0, (o[1] + reach * d[sky, 1]) / 15.0, cv2.BORDER_WRAP)
        cloud = cloud.reshape(-1, 1) * np.clip(up * 8.0, 0.0, 1.0)[:, None]
        colour[sky] = gradient * (1 - cloud) + CLOUD * cloud
    if rng is not None:
        colour += 1.5 * rng.standard_normal(colour.shape, dtype=np.float32)
    image = np.clip(colour + 0.5, 0, 255).astype(np.uint8).reshape(h, w, 3)
    cls = cls.reshape(h, w)
    return image, LABELS[cls], cls


NEAR = 0.05  # metres: the camera sees nothing closer
BOX_EDGES = np.array([(i, i | bit) for bit in (1, 2, 4) for i in range(8) if not i & bit])  # corners differ in one bit


@functools.lru_cache(maxsize=8)
def _rays(K: bytes, width: int, height: int) -> np.ndarray:
    """Unit viewing rays of every pixel (row-major) in the optical frame; pixel centres at integers."""
    v, u = np.mgrid[0:height, 0:width]
    rays = _rotate(np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1), np.linalg.inv(np.frombuffer(K).reshape(3, 3)))
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _rotate(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """points @ R.T without BLAS, whose threads only cost time for a 3-column product."""
    return sum(points[:, i : i + 1] * R[:, i] for i in range(R.shape[1]))


def _corners(kind: int, obj: np.ndarray) -> np.ndarray:
    """The 8 corners of an obstacle's bounding box, corner 4i + 2j + k at (x_i, y_j, z_k)."""
    if kind == TRUNK:
        x, y, r, height = obj[:4]
        lo, hi = (x - r, y - r, 0.0), (x + r, y + r, height)
    elif kind == BUSH:
        x, y, z, r, rz = obj[:5]
        lo, hi = (x - r, y - r, max(z - rz, 0.0)), (x + r, y + r, z + rz)
    else:
        x, y, yaw, length, thick, height = obj[:6]
        c, s = math.cos(yaw), math.sin(yaw)
        ends = [(x + a * c - b * s, y + a * s + b * c) for a in (-length / 2, length / 2) for b in (-thick / 2, thick / 2)]
        return np.array([(ex, ey, z) for ex, ey in ends for z in (0.0, height)])
    return np.array([(a, b, c) for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])


def _in_view(kind: int, rows: np.ndarray, T_camera_world: Pose, camera: CameraInfo) -> np.ndarray:
    """Which obstacles' bounding spheres reach into the view frustum (with a 2-pixel margin)
    within VIEW_DISTANCE. Rays cannot hit the others (or, beyond VIEW_DISTANCE, barely show
    them through the haze), so a frame costs the same however long the route is.
    """
    if kind == TRUNK:
        centre = np.c_[rows[:, :2], rows[:, 3] / 2]
        radius = np.hypot(rows[:, 2], rows[:, 3] / 2)
    elif kind == BUSH:
        centre, radius = rows[:, :3], np.maximum(rows[:, 3], rows[:, 4])
    else:
        centre = np.c_[rows[:, :2], rows[:, 5] / 2]
        radius = np.sqrt((rows[:, 3] / 2) ** 2 + (rows[:, 4] / 2) ** 2 + (rows[:, 5] / 2) ** 2)
    x, y, z = T_camera_world.apply(centre).T
    (fx, _, cx), (_, fy, cy) = camera.K[0], camera.K[1]
    inside = (z + radius >= NEAR) & (z - radius <= VIEW_DISTANCE)
    for f, c, lateral, edges in ((fx, cx, x, (-2.0, camera.width + 2.0)), (fy, cy, y, (-2.0, camera.height + 2.0))):
        for edge, sign in zip(edges, (1.0, -1.0)):  # plane through the optical centre and an image edge
            distance = sign * (f * lateral + (c - edge) * z) / math.hypot(f, c - edge)
            inside &= distance >= -radius
    return inside


def _screen_box(corners: np.ndarray, T_camera_world: Pose, camera: CameraInfo) -> np.ndarray | None:
    """Flat indices of the pixels whose rays may hit an object with these bounding corners, or None."""
    p = T_camera_world.apply(corners)
    a, b = p[BOX_EDGES[:, 0]], p[BOX_EDGES[:, 1]]
    cross = (a[:, 2] - NEAR) * (b[:, 2] - NEAR) < 0
    k = (NEAR - a[cross, 2]) / (b[cross, 2] - a[cross, 2])
    front = np.concatenate([p[p[:, 2] >= NEAR], a[cross] + k[:, None] * (b[cross] - a[cross])])  # box clipped to z >= NEAR
    if not len(front):
        return None
    uv = front @ camera.K.T
    uv = uv[:, :2] / uv[:, 2:]
    w, h = camera.width, camera.height
    u0, v0 = np.maximum(np.floor(uv.min(0)).astype(int) - 1, 0)
    u1, v1 = np.minimum(np.ceil(uv.max(0)).astype(int) + 2, (w, h))
    if u0 >= u1 or v0 >= v1:
        return None
    return (np.arange(v0, v1)[:, None] * w + np.arange(u0, u1)[None, :]).ravel()


def _first_root(a, b, c):
    """The smaller root of a t^2 + b t + c = 0 where it is real and positive, else inf."""
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    return np.where((disc > 0) & (a > 1e-12) & (t > 0), t, np.inf)


def _hit_trunk(o, d, obj):
    x, y, r, height = obj[:4]
    ox, oy = o[0] - x, o[1] - y
    t = _first_root(d[:, 0] ** 2 + d[:, 1] ** 2, 2 * (d[:, 0] * ox + d[:, 1] * oy), ox * ox + oy * oy - r * r)
    z = o[2] + t * d[:, 2]
    t = np.where((z >= 0) & (z <= height), t, np.inf)
    nx, ny = (ox + t * d[:, 0]) / r, (oy + t * d[:, 1]) / r
    normal = np.column_stack([nx, ny, np.zeros_like(nx)])
    return t, normal, np.arctan2(ny, nx) * r, z


def _hit_bush(o, d, obj):
    centre, radii = np.array(obj[:3]), np.array([obj[3], obj[3], obj[4]])
    q, e = (o - centre) / radii, d / radii
    t = _first_root((e * e).sum(1), 2 * (e @ q), q @ q - 1.0)
    local = np.where(np.isfinite(t)[:, None], o - centre + t[:, None] * d, 0.0)
    normal = local / radii**2
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return t, normal, np.arctan2(local[:, 1], local[:, 0]) * obj[3], local[:, 2] + obj[2]


def _hit_wall(o, d, obj):
    x, y, yaw, length, thick, height = obj[:6]
    c, s = math.cos(yaw), math.sin(yaw)
    to_local = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    lo = to_local @ (o - (x, y, height / 2))
    ld = d @ to_local.T
    half = np.array([length / 2, thick / 2, height / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - lo) / ld, (half - lo) / ld
    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
    t_near, axis = near.max(1), near.argmax(1)
    t = np.where((t_near < far.min(1)) & (t_near > 0), t_near, np.inf)
    local_normal = np.zeros_like(ld)
    local_normal[np.arange(len(ld)), axis] = -np.sign(ld[np.arange(len(ld)), axis])
    p = lo + np.where(np.isfinite(t), t, 0.0)[:, None] * ld
    return t, local_normal @ to_local, p[:, 0] + p[:, 1], p[:, 2] + height / 2


# --- the robot -----------------------------------------------------------------------


def front_camera(width: int = 320, height: int = 240) -> CameraInfo:
    """0.6 m up, 0.3 m ahead of the base, pitched 20 degrees down; about 64 degrees horizontal field of view."""
    return _camera("front", width, height, x=0.3, z=0.6, yaw=0.0, pitch=math.radians(20), use_for_training=True)


def rear_camera(width: int = 320, height: int = 240, use_for_training: bool = False) -> CameraInfo:
    return _camera("rear", width, height, x=-0.3, z=0.6, yaw=math.pi, pitch=math.radians(20),
                   use_for_training=use_for_training)


def _camera(name, width, height, *, x, z, yaw, pitch, use_for_training) -> CameraInfo:
    f = 0.8 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    optical = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # columns: optical x, y, z in base axes
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    tilt = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])  # +pitch turns forward (x) towards the ground
    turn = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = turn @ tilt @ optical
    m[:3, 3] = (x, 0.0, z)
    return CameraInfo(name=name, width=width, height=height, K=K, T_base_camera=Pose(m),
                      use_for_training=use_for_training)


def base_pose(x: float, y: float, yaw: float) -> Pose:
    return Pose.from_xyz_quat((x, y, 0.0), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)))


def drive(world: World, duration: float, rate: float, speed: float, rng: np.random.Generator) -> np.ndarray:
    """The demonstration at `rate` Hz: rows t, x, y, yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz.

    The operator commands `speed` forward (ramped over the first second) and steers by
    pure pursuit along the route; the robot moves at the command times the traction under
    it (first-order lag of 0.15 s) plus noise, and the pose integrates that measured motion.
    """
    dt, route = 1.0 / rate, world.route
    x, y, yaw, traction, near = 0.0, 0.0, float(route[0, 2]), 1.0, 0
    ahead = int(LOOKAHEAD / ROUTE_STEP)
    rows = []
    for k in range(int(round(duration * rate))):
        t = k * dt
        window = route[near:near + 3 * ahead, :2]
        near += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
        tx, ty = route[min(near + ahead, len(route) - 1), :2] - (x, y)
        fx, fy = tx * math.cos(yaw) + ty * math.sin(yaw), -tx * math.sin(yaw) + ty * math.cos(yaw)
        cmd_vx = speed * min(1.0, t)
        cmd_wz = float(np.clip(cmd_vx * 2.0 * fy / max(fx * fx + fy * fy, 1e-6), -1.0, 1.0))
        ground = TRACTION[world.terrain(np.array([[x, y]]))[0]]
        traction += (ground - traction) * min(1.0, dt / 0.15)
        vx, vy, wz = np.array([cmd_vx, 0.0, cmd_wz]) * traction + rng.normal(0.0, 0.02, 3)
        rows.append((t, x, y, yaw, vx, vy, wz, cmd_vx, 0.0, cmd_wz))
        x += (vx * math.cos(yaw) - vy * math.sin(yaw)) * dt
        y += (vx * math.sin(yaw) + vy * math.cos(yaw)) * dt
        yaw += wz * dt
    return np.array(rows)


# --- the recording -------------------------------------------------------------------


def simulate(out: str | Path, *, seed: int = 0, duration: float = 60.0, size: tuple[int, int] = (320, 240),
             fps: float = 10.0, rate: float = 50.0, speed: float = 1.0, rear: str | None = None,
             heldout: int = 24) -> Path:
    """Write a recording of a demonstration to `out` and `heldout` labelled unseen views to out/heldout/.

    `rear`: None (front camera only), "infer" (a rear camera, inference only) or
    "train" (a rear camera also used for training). `rate` must be a whole multiple of `fps`.
    """
    out = Path(out)
    width, height = size
    step = rate / fps
    if not (duration > 0 and speed > 0 and fps > 0 and abs(step - round(step)) < 1e-9 and step >= 1):
        raise InputError(f"simulate: duration = {duration}, speed = {speed}, fps = {fps}, rate = {rate}: "
                         "expected duration, speed, fps > 0 and rate a whole multiple of fps")
    if width < 32 or height < 24 or heldout < 0 or seed < 0:
        raise InputError(f"simulate: size = {width}x{height}, heldout = {heldout}, seed = {seed}: expected at least "
                         "32x24, heldout >= 0 and seed >= 0")
    if rear not in (None, "infer", "train"):
        raise InputError(f"simulate: rear = {rear!r}; expected None, 'infer' or 'train'")
    world = make_world(seed, speed * duration)
    cameras = [front_camera(width, height)]
    if rear:
        cameras.append(rear_camera(width, height, use_for_training=rear == "train"))
    states = drive(world, duration, rate, speed, np.random.default_rng([seed, 1]))
    with RecordingWriter(out, robot=ROBOT, cameras=cameras, extra_columns=("wz", "cmd_wz")) as writer:
        for k, (t, x, y, yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz) in enumerate(states):
            pose = base_pose(x, y, yaw)
            writer.add_state(RobotState(t=t, T_world_base=pose, v=(vx, vy), cmd=(cmd_vx, cmd_vy),
                                        extra={"wz": wz, "cmd_wz": cmd_wz}))
            if k % round(step):
                continue
            for c, camera in enumerate(cameras):
                image, label, _ = render(world, camera, pose @ camera.T_base_camera, np.random.default_rng([seed, 2, c, k]))
                writer.add_frame(camera.name, t, image)
                writer.add_label(camera.name, t, label)
    _write_heldout(world, cameras[0], out / "heldout", heldout, np.random.default_rng([seed, 3]))
    return out


def parse_size(text: str) -> tuple[int, int]:
    """'320x240' -> (320, 240)."""
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise InputError(f"size '{text}': expected WIDTHxHEIGHT in pixels, e.g. 320x240")
    return int(width), int(height)


def _write_heldout(world: World, camera: CameraInfo, folder: Path, count: int, rng: np.random.Generator) -> None:
    """Views from poses the demonstration never had: 2-7 m off the trail, half of them facing a mud patch within 8 m.

    Each view has its image, its label and its class ids (8-bit PNG, CLASS_NAMES order) under one stem.
    """
    images, labels, classes = folder / "images", folder / "labels", folder / "classes"
    images.mkdir(parents=True)
    labels.mkdir()
    classes.mkdir()
    obstacles = np.concatenate([world.trunks[:, [0, 1, 2]], world.bushes[:, [0, 1, 3]],
                                world.walls[:, [0, 1, 3]] * (1, 1, 0.5)])
    written = 0
    for _ in range(50 * max(count, 1)):
        if written == count:
            break
        s = rng.uniform(0.0, (len(world.route) - 1) * ROUTE_STEP)
        x, y, _ = _at(world.route, s, rng.choice([-1, 1]) * rng.uniform(2.0, 7.0))
        if written % 2:  # facing the nearest mud patch, when it is close enough to be seen
            gap = np.hypot(world.mud[:, 0] - x, world.mud[:, 1] - y)
            if gap.min() > MUD_VIEW:
                continue
            mx, my = world.mud[np.argmin(gap)]
            yaw = math.atan2(my - y, mx - x) + rng.uniform(-0.3, 0.3)
        else:
            yaw = rng.uniform(-math.pi, math.pi)
        if len(obstacles) and np.min(np.hypot(obstacles[:, 0] - x, obstacles[:, 1] - y) - obstacles[:, 2]) < 1.0:
            continue
        image, label, cls = render(world, camera, base_pose(x, y, yaw) @ camera.T_base_camera,
                                   np.random.default_rng([int(rng.integers(2**31)), 4]))
        if (label == LABEL_UNTRAVERSABLE).mean() < 0.03 or (label == LABEL_TRAVERSABLE).mean() < 0.15:
            continue  # a view for evaluation shows both kinds of ground truth
        name = f"{written:04d}.png"
        cv2.imwrite(str(images / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(labels / name), label)
        cv2.imwrite(str(classes / name), cls.astype(np.uint8))  # class ids, CLASS_NAMES order
        written += 1
    if written < count:
        shutil.rmtree(folder)
        raise InputError(f"simulate: found only {written} of {count} held-out views showing both kinds of terrain")
