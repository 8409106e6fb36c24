"""Simulated outdoor worlds seen from a driving robot, with ground truth (docs/recordings.md).

A world is a ground plane whose terrain comes from smooth fields on a 10 cm grid (read
bilinearly, so class edges stay smooth at any distance), textured with tileable images
in world coordinates, mip-mapped so that far terrain keeps its mean colour without
aliasing. Obstacles (upright and lying cylinders, ellipsoids, boxes) are ray-cast per
pixel with a depth test, sky above the horizon. An operator drives a pure-pursuit
demonstration along a curved route that crosses every traversable ground class and once
a low-traction patch; the measured velocity is the command times the traction under the
robot plus noise, and the pose integrates it.

The world families (`worlds.FAMILIES`) differ in layout, textures, traction and light:
`park` (the original: scikit-image's photographs, tinted), `photo` (tiles cut from the
shipped real photographs only), `forest` (hard-edged sun flecks through a canopy) and
`meadow` (drifting cloud shadows, light that dims and brightens over time).

`simulate(out, world=..., seed=...)` writes a recording with a label image per frame and
a held-out folder of labelled views from poses off the demonstration. Same seed, same bytes.
"""

from __future__ import annotations

import functools
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.ndimage import distance_transform_edt, gaussian_filter
from scipy.spatial import cKDTree
from skimage import data as photos
from tqdm import tqdm

from ..core.errors import InputError
from ..core.geometry import Pose
from ..core.types import CameraInfo, RobotInfo, RobotState
from .recording import LABEL_IGNORE, LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, RecordingWriter
from .worlds import (BOG, BRUSHWOOD, BUSH, CLASS_LABELS, CLASS_NAMES, FOREST_FLOOR, GRASS, IVY, LEAF_LITTER, LOG, MUD, PATH,
                     ROOT, SKY, TALL_GRASS, TRUNK, WALL, family)

LABELS = np.array([CLASS_LABELS[c] for c in range(len(CLASS_NAMES))], np.uint8)  # label image value per class id
assert (LABELS[GRASS], LABELS[MUD], LABELS[SKY]) == (LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, LABEL_IGNORE)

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
TEXTURES = Path(__file__).parent / "textures"  # the photo family's tiles, cut by `photo_textures`


@dataclass(frozen=True, eq=False)
class Material:
    """A tileable texture's mip levels side by side in one atlas, each inside a one-texel wrapped border."""

    atlas: np.ndarray  # float32 RGB
    sizes: np.ndarray  # side of each level, texels: S, S/2, ..., 4
    columns: np.ndarray  # atlas column of each level's first texel
    period: tuple[float, float]  # metres one tile spans along u (columns) and v (rows)


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Obstacles of one class and one shape, a row each, its brightness factor (tint) last.

    Columns per shape: "pillar" (upright cylinder) x, y, radius, height; "ellipsoid" x, y,
    z, radius xy, radius z; "box" x, y, yaw, length, thickness, height; "log" (a cylinder
    lying along yaw) x, y, z, yaw, length, radius.
    """

    cls: int
    shape: str
    rows: np.ndarray
    visible: float = VIEW_DISTANCE  # metres: beyond, they are too thin to draw


@dataclass(frozen=True, eq=False)
class Light:
    """A world's sky, haze and sunlight; the defaults are park's (a fixed sun, nothing casts shadows).

    `sunlit` is a tileable map (1 sunlit .. 0 in shadow) of a layer `height` metres up, a
    canopy or clouds, `period` metres a tile, drifting with `wind` (m/s); a surface point
    looks at it along the sun, so its shadows lie on the ground and on obstacles alike.
    `dimming` rows (amplitude, period s, phase) scale all light by 1 + sum a sin(2 pi t / P + phase).
    """

    horizon: np.ndarray = field(default_factory=lambda: HORIZON)  # sky colour at the horizon
    zenith: np.ndarray = field(default_factory=lambda: ZENITH)
    clouds: bool = True  # in the sky
    haze: float = HAZE  # metres at which 63 % of a colour is haze
    fog: np.ndarray = field(default_factory=lambda: HORIZON)  # the haze's colour
    ambient: float = AMBIENT  # sky light; `direct`: sunlight, both relative to park's shading
    direct: float = DIFFUSE
    sunlit: np.ndarray | None = None
    height: float = 0.0
    period: float = 1.0
    wind: tuple[float, float] = (0.0, 0.0)
    dimming: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def varies(self) -> bool:
        """Whether it changes park's shading at all."""
        return self.sunlit is not None or len(self.dimming) > 0 or (self.ambient, self.direct) != (AMBIENT, DIFFUSE)

    def overall(self, t: float) -> float:
        a, period, phase = self.dimming.T
        return float(1.0 + (a * np.sin(2 * np.pi * t / period + phase)).sum())

    def relight(self, points: np.ndarray, cosine: np.ndarray, t: float) -> np.ndarray:
        """Factor on park's shading of surface points (N x 3) whose normals make `cosine` with the sun."""
        sun: float | np.ndarray = 1.0
        if self.sunlit is not None:
            reach = (self.height - points[:, 2]) / SUN[2]  # along the sun, up to the layer
            n = self.sunlit.shape[0]
            x = (points[:, 0] + reach * SUN[0] - self.wind[0] * t) / self.period
            y = (points[:, 1] + reach * SUN[1] - self.wind[1] * t) / self.period
            sun = _remap(self.sunlit, np.mod(x, 1.0) * n - 0.5, np.mod(y, 1.0) * n - 0.5, cv2.BORDER_WRAP)
        return self.overall(t) * (self.ambient + self.direct * sun * cosine) / (AMBIENT + DIFFUSE * cosine)


@dataclass(frozen=True, eq=False)
class World:
    """Terrain fields, obstacles, light and the demonstration route; build one with `make_world`."""

    origin: np.ndarray  # world xy of field cell (0, 0)
    fields: np.ndarray  # H x W x C float32: one per ground layer (> 0 inside it), brightness variation last
    route: np.ndarray  # N x 3: x, y, heading, every ROUTE_STEP metres
    obstacles: tuple[Obstacles, ...]  # one group per class, drawn in this order
    mud: np.ndarray  # N x 2: centres of the low-traction patches
    base: int  # ground class outside every layer
    layers: tuple[tuple[int, int], ...]  # (field channel, ground class): each paints over the ones before
    family: str = "park"
    light: Light = field(default_factory=Light)

    def sample(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear field values (N x C) at world points (N x 2); beyond the grid the border repeats."""
        cells = (np.asarray(xy, np.float64) - self.origin) / GRID
        return _remap(self.fields, cells[:, 0], cells[:, 1], cv2.BORDER_REPLICATE)

    def terrain(self, xy: np.ndarray) -> np.ndarray:
        """Ground class at world points (N x 2)."""
        return self.classify(self.sample(xy))

    def classify(self, fields: np.ndarray) -> np.ndarray:
        cls = np.full(len(fields), self.base, np.int8)
        for channel, c in self.layers:
            cls[fields[:, channel] > 0] = c
        return cls

    def rows(self, cls: int) -> np.ndarray:
        """The rows of the obstacles of class `cls` (none: an empty array)."""
        return next((g.rows for g in self.obstacles if g.cls == cls), np.zeros((0, 7)))


def make_world(seed: int, length: float, world: str = "park") -> World:
    """A world of family `world` with a route of `length` metres; its terrain is scheduled for a drive of that length."""
    family(world)
    return _LAYOUTS[world](seed, length)


@functools.cache
def traction_table(world: str) -> np.ndarray:
    """Measured / commanded speed per class id in family `world` (NaN where it has no such ground)."""
    table = np.full(len(CLASS_NAMES), np.nan)
    for c, value in family(world).traction.items():
        table[c] = value
    return table


# --- layouts -------------------------------------------------------------------------


def _park(seed: int, length: float) -> World:
    """A gravel trail through grass with a stretch over grass and one of tall grass, mud across it; trunks, bushes, a wall."""
    rng = np.random.default_rng(seed)
    route, reach, tree, origin, shape, dist, s = _layout(rng, length, (0.12, 0.25), (15.0, 40.0))

    def noise(sigma_m):
        return _noise(rng, shape, sigma_m)

    # the trail: gravel, then a stretch over grass, gravel with the mud crossing, tall grass, gravel
    s_grass, s_mud, s_tall = (f * length * rng.uniform(0.9, 1.1) for f in (0.17, 0.35, 0.62))
    half_gap = float(np.clip(0.05 * length, 1.0, 3.0))
    gap_grass, gap_tall = _window(s, s_grass, half_gap), _window(s, s_tall, half_gap)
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
    mud = _patches(shape, origin, patches) + 0.15 * noise(0.25)
    shade = 0.7 * noise(1.5) + 0.3 * noise(0.3)
    fields = np.stack([path, tall, mud, shade], -1).astype(np.float32)

    trunks, bushes, walls = _place_obstacles(rng, route, tree, reach)
    return World(origin=origin, fields=fields, route=route, mud=np.array([p[:2] for p in patches]),
                 obstacles=(Obstacles(TRUNK, "pillar", trunks), Obstacles(BUSH, "ellipsoid", bushes),
                            Obstacles(WALL, "box", walls)),
                 base=GRASS, layers=((1, TALL_GRASS), (0, PATH), (2, MUD)), family="park")


def _photo(seed: int, length: float) -> World:
    """A winding forest-floor path through ground ivy that ends halfway, the drive going on over the ivy; mud across
    the path; brushwood piles and trunks."""
    rng = np.random.default_rng([seed, 1])
    route, reach, tree, origin, shape, dist, s = _layout(rng, length, (0.15, 0.35), (12.0, 30.0))
    s_mud, s_end = (f * length * rng.uniform(0.9, 1.1) for f in (0.3, 0.6))
    ends = np.clip((s - s_end) / 2.0, 0.0, 1.0)  # the path narrows to nothing over 2 m
    path = 0.7 - 2.0 * ends - dist + 0.12 * _noise(rng, shape, 0.3)
    patches = [_beside(route, s_mud, 0.0, 0.55, 1.3)] + _side_patches(rng, route, reach, s_mud, 0.7, (3.0, 9.0))
    mud = _patches(shape, origin, patches) + 0.15 * _noise(rng, shape, 0.25)
    shade = 0.6 * _noise(rng, shape, 2.0) + 0.4 * _noise(rng, shape, 0.4)
    room = _Room(tree)
    trunks = [(x, y, r, rng.uniform(9.0, 18.0), rng.uniform(0.85, 1.15))
              for x, y, r in room.scatter(rng, route, reach, int(0.35 * reach), (2.0, 14.0), (0.12, 0.35), 1.6)]
    piles = []
    for x, y, r in room.scatter(rng, route, reach, int(0.45 * reach), (2.0, 10.0), (0.7, 1.6), 1.4):
        rz = r * rng.uniform(0.45, 0.75)
        piles.append((x, y, -0.2 * rz, r, rz, rng.uniform(0.85, 1.15)))
    light = Light(horizon=np.array([238.0, 242, 238]), zenith=np.array([236.0, 243, 245]), clouds=False,
                  fog=np.array([226.0, 232, 230]))  # the photographs' overexposed sky
    return World(origin=origin, fields=np.stack([path, mud, shade], -1).astype(np.float32), route=route,
                 mud=np.array([p[:2] for p in patches]),
                 obstacles=(Obstacles(TRUNK, "pillar", _array(trunks, 5)), Obstacles(BRUSHWOOD, "ellipsoid", _array(piles, 6))),
                 base=IVY, layers=((0, PATH), (1, MUD)), family="photo", light=light)


def _forest(seed: int, length: float) -> World:
    """A leaf-litter trail over the forest floor, lost for one stretch, with a bog across it; dense trunks with roots,
    fallen logs; sun flecks through a canopy."""
    rng = np.random.default_rng([seed, 2])
    route, reach, tree, origin, shape, dist, s = _layout(rng, length, (0.1, 0.3), (12.0, 35.0))
    s_bog, s_lost = (f * length * rng.uniform(0.9, 1.1) for f in (0.38, 0.66))
    lost = _window(s, s_lost, float(np.clip(0.05 * length, 1.0, 3.0)))  # the drive crosses the forest floor here
    trail = 0.6 - 1.4 * lost - dist + 0.18 * _noise(rng, shape, 0.4)
    patches = [_beside(route, s_bog, 0.0, 0.5, 1.6)] + _side_patches(rng, route, reach, s_bog, 0.6, (3.0, 10.0))
    bog = _patches(shape, origin, patches) + 0.2 * _noise(rng, shape, 0.3)
    shade = 0.6 * _noise(rng, shape, 1.0) + 0.4 * _noise(rng, shape, 0.2)

    room = _Room(tree)
    trunks = [(x, y, r, rng.uniform(16.0, 28.0), rng.uniform(0.75, 1.15))
              for x, y, r in room.scatter(rng, route, reach, int(1.6 * reach), (1.8, 24.0), (0.12, 0.45), 1.6)]
    logs = []
    for _ in range(int(0.4 * reach)):
        x, y, _ = _spot(rng, route, reach, (2.0, 12.0))
        r, long, yaw = rng.uniform(0.12, 0.3), rng.uniform(2.0, 6.0), rng.uniform(-np.pi, np.pi)
        axis = np.linspace(-long / 2, long / 2, 9)[:, None] * (math.cos(yaw), math.sin(yaw))
        if room.take(np.array([x, y]) + axis, r, 1.3):
            logs.append((x, y, 0.85 * r, yaw, long, r, rng.uniform(0.8, 1.1)))
    roots = []
    for x, y, r, _, _ in trunks:  # two to four roots wind from a trunk's foot, clear of the route
        if tree.query([x, y])[0] > 7.0:
            continue
        for heading in rng.uniform(0, 2 * np.pi) + np.arange(rng.integers(2, 5)) * 2 * np.pi / 4:
            start, width = np.array([x, y]) + 0.8 * r * np.array([math.cos(heading), math.sin(heading)]), min(0.08, 0.3 * r)
            for _ in range(4):
                heading += rng.normal(0.0, 0.5)
                long = rng.uniform(0.25, 0.5)
                end = start + long * np.array([math.cos(heading), math.sin(heading)])
                if tree.query(end)[0] < 0.9 + width:
                    break
                # a segment reaches a radius into the next, so that no flat end shows at a bend
                roots.append((*(start + end) / 2, 0.3 * width, heading, long + width, width, rng.uniform(0.8, 1.1)))
                start = end
    canopy = Light(horizon=np.array([214.0, 226, 214]), zenith=np.array([236.0, 240, 234]), clouds=False, haze=45.0,
                   fog=np.array([58.0, 70, 54]), ambient=0.35, direct=1.0, sunlit=_canopy(rng), height=20.0, period=24.0)
    return World(origin=origin, fields=np.stack([trail, bog, shade], -1).astype(np.float32), route=route,
                 mud=np.array([p[:2] for p in patches]),
                 obstacles=(Obstacles(TRUNK, "pillar", _array(trunks, 5)), Obstacles(LOG, "log", _array(logs, 7)),
                            Obstacles(ROOT, "log", _array(roots, 7), visible=15.0)),
                 base=FOREST_FLOOR, layers=((0, LEAF_LITTER), (1, BOG)), family="forest", light=canopy)


def _meadow(seed: int, length: float) -> World:
    """A mown strip through tall grass, interrupted twice so the drive walks through the tall grass, mud across it;
    bushes; cloud shadows drifting over it all and light that dims and brightens."""
    rng = np.random.default_rng([seed, 3])
    route, reach, tree, origin, shape, dist, s = _layout(rng, length, (0.08, 0.2), (25.0, 60.0))
    s_tall, s_mud, s_tall2 = (f * length * rng.uniform(0.9, 1.1) for f in (0.18, 0.42, 0.66))
    half = float(np.clip(0.08 * length, 1.5, 6.0))
    tall = np.maximum(_window(s, s_tall, half), _window(s, s_tall2, half))
    strip = 0.9 - 2.0 * tall - dist + 0.1 * _noise(rng, shape, 0.5)
    patches = [_beside(route, s_mud, 0.0, 0.6, 1.5)] + _side_patches(rng, route, reach, s_mud, 0.7, (3.0, 9.0))
    mud = _patches(shape, origin, patches) + 0.15 * _noise(rng, shape, 0.25)
    shade = 0.7 * _noise(rng, shape, 3.0) + 0.3 * _noise(rng, shape, 0.5)
    bushes = []
    for x, y, r in _Room(tree).scatter(rng, route, reach, int(1.1 * reach), (1.6, 14.0), (0.45, 1.4), 1.2):
        rz = r * rng.uniform(0.6, 1.0)
        bushes.append((x, y, rz * rng.uniform(0.3, 0.6), r, rz, rng.uniform(0.85, 1.15)))
    speed, heading = rng.uniform(2.0, 3.5), rng.uniform(0, 2 * np.pi)
    wind = (speed * math.cos(heading), speed * math.sin(heading))
    dimming = np.array([(0.12, rng.uniform(40.0, 80.0), rng.uniform(0, 2 * np.pi)),
                        (0.06, rng.uniform(15.0, 30.0), rng.uniform(0, 2 * np.pi))])
    clouds = Light(ambient=0.5, direct=0.6, sunlit=_cloud_shadows(rng), height=1000.0, period=150.0, wind=wind,
                   dimming=dimming)
    return World(origin=origin, fields=np.stack([strip, mud, shade], -1).astype(np.float32), route=route,
                 mud=np.array([p[:2] for p in patches]), obstacles=(Obstacles(BUSH, "ellipsoid", _array(bushes, 6)),),
                 base=TALL_GRASS, layers=((0, GRASS), (1, MUD)), family="meadow", light=clouds)


_LAYOUTS = {"park": _park, "photo": _photo, "forest": _forest, "meadow": _meadow}


def _layout(rng, length: float, amp, wavelength):
    """The route (beyond `length`: the operator looks ahead) and a field grid around it, with per cell the distance
    to the route and the arc length of its nearest point (to within half a cell)."""
    route = _route(rng, length + 10.0, amp, wavelength)
    reach = (len(route) - 1) * ROUTE_STEP  # scenery spreads along all of it
    tree = cKDTree(route[:, :2])
    origin = route[:, :2].min(0) - MARGIN
    shape = tuple(np.ceil((route[:, :2].max(0) + MARGIN - origin) / GRID).astype(int)[::-1])
    on_route = np.ones(shape, bool)
    col, row = np.round((route[:, :2] - origin) / GRID).astype(int).T
    on_route[row, col] = False
    arc = np.zeros(shape)
    arc[row, col] = np.arange(len(route)) * ROUTE_STEP
    dist, (near_row, near_col) = distance_transform_edt(on_route, sampling=GRID, return_indices=True)
    return route, reach, tree, origin, shape, dist, arc[near_row, near_col]


def _route(rng, length: float, amp=(0.12, 0.25), wavelength=(15.0, 40.0)) -> np.ndarray:
    """A smooth curve from the origin along +x: heading is a sum of three slow sinusoids of arc length."""
    s = np.arange(0.0, length + ROUTE_STEP, ROUTE_STEP)
    amp, lam, phase = rng.uniform(*amp, 3), rng.uniform(*wavelength, 3), rng.uniform(0, 2 * np.pi, 3)
    heading = (amp[:, None] * np.sin(2 * np.pi * s / lam[:, None] + phase[:, None])).sum(0)
    heading -= heading[0]
    steps = np.stack([np.cos(heading), np.sin(heading)], -1) * ROUTE_STEP
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, 0)[:-1]])
    return np.column_stack([xy, heading])


def _noise(rng, shape, sigma_m: float) -> np.ndarray:
    field = gaussian_filter(rng.standard_normal(shape), sigma_m / GRID, mode="nearest")
    return (field / field.std()).astype(np.float32)


def _window(s: np.ndarray, centre: float, half: float) -> np.ndarray:
    """1 within `half` metres of route position `centre`, with smooth 1 m edges."""
    x = np.clip(half + 1.0 - np.abs(s - centre), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _at(route, s: float, offset: float = 0.0) -> tuple[float, float, float]:
    """x, y and the route's heading `offset` metres left of the route at arc length s."""
    x, y, h = route[min(int(s / ROUTE_STEP), len(route) - 1)]
    return x - offset * math.sin(h), y + offset * math.cos(h), h


def _beside(route, s: float, offset: float, a: float, b: float) -> tuple:
    """A low-traction ellipse: centre x, y `offset` metres left of the route at s, semi-axes a along and b across, yaw."""
    x, y, h = _at(route, s, offset)
    return x, y, a, b, h


def _mud_on_route(route, s: float) -> tuple:
    return _beside(route, s, 0.0, 0.6, 1.4)  # ~1.2 m long across the whole trail


def _side_patches(rng, route, reach: float, s_crossing: float, inner: float, out: tuple[float, float]) -> list:
    """Low-traction ellipses beside the route (inner edge `inner` m from its centre line, off the footprint)
    away from the crossing, and out at `out` metres."""
    patches = []
    for _ in range(rng.integers(3, 6)):
        s_side, b = rng.uniform(3.0, reach), rng.uniform(0.5, 1.0)
        if abs(s_side - s_crossing) > 4.0:
            patches.append(_beside(route, s_side, rng.choice([-1, 1]) * (inner + b), rng.uniform(0.6, 1.3), b))
    for _ in range(rng.integers(2, 5)):
        size = rng.uniform(0.8, 2.0)
        patches.append(_beside(route, rng.uniform(0, reach), rng.choice([-1, 1]) * rng.uniform(*out), size,
                               size * rng.uniform(0.5, 1.0)))
    return patches


def _patches(shape, origin, patches) -> np.ndarray:
    """1 - elliptic distance to the nearest patch centre (x, y, a, b, yaw), each over its own window of cells; -1 far out."""
    field = np.full(shape, -1.0, np.float32)
    for cx, cy, a, b, yaw in patches:
        extent = 2 * max(a, b)  # beyond it 1 - distance <= -1, the background
        c0, r0 = np.maximum((np.array([cx, cy]) - extent - origin) // GRID, 0).astype(int)
        c1, r1 = np.minimum((np.array([cx, cy]) + extent - origin) // GRID + 1, shape[::-1]).astype(int)
        rows, cols = slice(r0, max(r1, r0)), slice(c0, max(c1, c0))
        r, c = np.mgrid[rows, cols]
        dx, dy = origin[0] + c * GRID - cx, origin[1] + r * GRID - cy
        along, across = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
        field[rows, cols] = np.maximum(field[rows, cols], 1.0 - np.hypot(along / a, across / b))
    return field


def _spot(rng, route, reach: float, offset: tuple[float, float]) -> tuple[float, float, float]:
    """A random point `offset` metres (a range) to either side of the route."""
    s = rng.uniform(0.0, reach)
    return _at(route, s, rng.choice([-1, 1]) * rng.uniform(*offset))


class _Room:
    """The ground obstacles have taken so far (circles): a new one keeps clear of the route and 0.5 m from them."""

    def __init__(self, tree: cKDTree):
        self.tree, self.taken = tree, np.zeros((0, 3))

    def take(self, points: np.ndarray, r: float, clearance: float) -> bool:
        """Take circles of radius r at `points` (k x 2) if all keep `clearance` + r from the route."""
        points = np.atleast_2d(points)
        if self.tree.query(points)[0].min() < clearance + r:
            return False
        gap = np.hypot(*(points[:, None, :] - self.taken[None, :, :2]).transpose(2, 0, 1)) - self.taken[:, 2] - r
        if gap.size and gap.min() <= 0.5:
            return False
        self.taken = np.concatenate([self.taken, np.c_[points, np.full(len(points), r)]])
        return True

    def scatter(self, rng, route, reach: float, tries: int, offset, radius, clearance: float) -> list:
        """Up to `tries` circles (x, y, r), r in the range `radius`, `offset` metres beside the route."""
        placed = []
        for _ in range(tries):
            (x, y, _), r = _spot(rng, route, reach, offset), rng.uniform(*radius)
            if self.take(np.array([x, y]), r, clearance):
                placed.append((x, y, r))
        return placed


def _array(rows: list, columns: int) -> np.ndarray:
    return np.array(rows, float).reshape(-1, columns)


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


def _canopy(rng) -> np.ndarray:
    """Gaps in a canopy, a tileable 512 x 512 map: 1 where the sun comes through, 0 in shade; edges a texel wide."""
    n = 512
    gaps = _normalised(np.sum([w * _normalised(gaussian_filter(rng.standard_normal((n, n)), sigma, mode="wrap"))
                               for w, sigma in ((1.0, 5.0), (0.7, 16.0))], axis=0))
    return np.clip((gaps - 0.45) / 0.08 + 0.5, 0.0, 1.0).astype(np.float32)  # about a third of the floor sunlit


def _cloud_shadows(rng) -> np.ndarray:
    """Cloud shadows, a tileable 256 x 256 map: 1 in sunshine, 0.25 under a cloud, soft edges."""
    n = 256
    cover = gaussian_filter(rng.standard_normal((n, n)), 14.0, mode="wrap")
    cover = np.clip((cover / cover.std() - 0.3) / 0.6, 0.0, 1.0)
    return (1.0 - 0.75 * cover * cover * (3 - 2 * cover)).astype(np.float32)


# --- textures ------------------------------------------------------------------------

# The photo family's tiles: photograph (tests/data/wvn_assets), x, y, width, height of the crop, in pixels
PHOTO_CROPS = {
    "ivy": ("forest_grass.png", 760, 700, 480, 320),  # ground ivy, foreshortened: the crop is wider than tall
    "path": ("forest_clean.png", 620, 800, 380, 240),  # the bare forest floor between the stumps
    "brushwood": ("forest_clean.png", 40, 530, 220, 220),  # the pile of branches on the left
    "bark": ("forest_clean.png", 600, 120, 36, 540),  # the middle of the pine trunk in the centre
}
TILE = 256  # texels per side of a cut tile


def photo_textures(folder: str | Path) -> dict[str, np.ndarray]:
    """The photo family's tiles cut from the real photographs in `folder`: TILE x TILE RGB uint8, seamless.

    Each crop's large-scale lighting is divided out (its brightness blurred over a quarter
    of the crop), so that a tile repeats without a bright and a dark side. The package
    ships their output in TEXTURES (`write_photo_textures`); nothing reads tests/ at run time.
    """
    tiles = {}
    for name, (file, x, y, w, h) in PHOTO_CROPS.items():
        image = cv2.imread(str(Path(folder) / file), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"{Path(folder) / file}: missing or not an image; expected the photograph of "
                             "tests/data/wvn_assets")
        crop = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)[y:y + h, x:x + w].astype(np.float64)
        brightness = crop.mean(2)
        crop *= (brightness.mean() / gaussian_filter(brightness, min(w, h) / 4, mode="reflect"))[..., None]
        tile = cv2.resize(crop, (TILE, TILE), interpolation=cv2.INTER_AREA)
        mean = tile.mean((0, 1))
        tile = np.stack([_seamless(tile[..., k]) for k in range(3)], -1) + mean
        tiles[name] = np.clip(np.round(tile), 0, 255).astype(np.uint8)
    return tiles


def write_photo_textures(folder: str | Path, out: str | Path = TEXTURES) -> None:
    """Cut the tiles from the photographs in `folder` and write them to `out` as NAME.png."""
    for name, tile in photo_textures(folder).items():
        cv2.imwrite(str(Path(out) / f"{name}.png"), cv2.cvtColor(tile, cv2.COLOR_RGB2BGR))


@functools.cache
def _tile(name: str) -> np.ndarray:
    """A shipped photo tile as float32 RGB."""
    image = cv2.imread(str(TEXTURES / f"{name}.png"), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(f"{TEXTURES / name}.png: missing; the package is incomplete, reinstall it")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32)


@functools.cache
def materials(world: str = "park") -> dict[int, Material]:
    """One material per class of family `world` but sky."""
    return _MATERIALS[world]()


def _park_materials() -> dict[int, Material]:
    """Coloured from scikit-image's grass, gravel and brick photographs."""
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


def _photo_materials() -> dict[int, Material]:
    """The real photographs' tiles only; mud is the path, darker and blurred."""
    path = _tile("path")
    mud = 0.55 * gaussian_filter(path, (6.0, 6.0, 0.0), mode="wrap")
    return {
        IVY: _material(_tile("ivy"), 1.2),
        PATH: _material(path, 1.1),
        MUD: _material(mud.astype(np.float32), 1.1),
        TRUNK: _material(_tile("bark"), 0.4, 4.0),
        BRUSHWOOD: _material(_tile("brushwood"), 1.2),
    }


def _forest_materials() -> dict[int, Material]:
    """Leaves and needles drawn one by one; bark from the photograph's pine."""
    rng = np.random.default_rng(23)
    litter = _leaves(rng, (74, 52, 36), 2600, (4.0, 10.0),
                     [(156, 96, 50), (182, 124, 62), (124, 74, 42), (196, 156, 84), (104, 70, 44)])
    moss = _colour(_normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 1.5, mode="wrap")), (84, 96, 52), 1.6)
    floor = _strokes(rng, moss, 2400, (5.0, 12.0), np.pi, [(168, 124, 76), (136, 100, 62), (196, 156, 100)])
    murk = _normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 6.0, mode="wrap"))
    water = np.clip((murk - 0.6) / 0.3, 0.0, 1.0)[..., None]
    tufts = np.clip((_normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 3.0, mode="wrap")) - 1.0) / 0.4, 0, 1)[..., None]
    bog = (_colour(murk, (46, 40, 30), 0.5) * (1 - water) + water * np.array([92, 100, 106], np.float32)) * (1 - tufts) \
        + tufts * np.array([64, 86, 40], np.float32)
    bark = _tile("bark")
    return {
        LEAF_LITTER: _material(litter, 0.8),
        FOREST_FLOOR: _material(floor, 0.9),
        BOG: _material(bog.astype(np.float32), 1.4),
        TRUNK: _material(bark * np.array([0.86, 0.78, 0.68], np.float32), 0.5, 4.0),  # the pine's bluish grey, browned
        LOG: _material(bark * np.array([1.0, 1.05, 0.78], np.float32), 0.6, 3.0),  # greyer, mossy
        ROOT: _material(bark * np.array([0.95, 0.8, 0.62], np.float32), 0.2, 1.0),
    }


def _meadow_materials() -> dict[int, Material]:
    """Mown grass from scikit-image's photograph, tall grass as blades drawn one by one, bushes as leaves of the
    tall grass's colours (so colour alone does not tell them apart), mud."""
    rng = np.random.default_rng(29)
    grass = _normalised(_seamless(photos.grass().astype(np.float64)))
    base = _colour(_normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 3.0, mode="wrap")), (70, 82, 38), 1.0)
    blades = [(158, 164, 86), (128, 144, 62), (176, 170, 104), (100, 124, 50)]
    tall = _strokes(rng, base, 3200, (10.0, 28.0), 0.5, blades, upright=True)
    bush = _leaves(rng, (54, 66, 30), 3000, (3.0, 7.0), blades)
    smooth = _normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 4.0, mode="wrap"))
    puddles = np.clip((_normalised(gaussian_filter(rng.standard_normal((TILE, TILE)), 12.0, mode="wrap")) - 0.9) / 0.6, 0, 1)
    wet = 0.6 * puddles[..., None]
    mud = _colour(smooth, (90, 72, 54), 0.5) * (1 - wet) + wet * np.array([118, 118, 116], np.float32)
    return {
        GRASS: _material(_colour(grass, (96, 140, 60), 1.0), 0.4),
        TALL_GRASS: _material(tall, 1.0),
        BUSH: _material(bush, 0.6),
        MUD: _material(mud.astype(np.float32), 1.5),
    }


_MATERIALS = {"park": _park_materials, "photo": _photo_materials, "forest": _forest_materials, "meadow": _meadow_materials}


def _wrapped(n: int, x: float, y: float, reach: float):
    """Offsets at which a mark of `reach` pixels at (x, y) must be drawn again so that the tile wraps."""
    xs = [0] + [d for d, edge in ((n, x < reach), (-n, x > n - reach)) if edge]
    ys = [0] + [d for d, edge in ((n, y < reach), (-n, y > n - reach)) if edge]
    return [(dx, dy) for dx in xs for dy in ys]


def _leaves(rng, base, count: int, size: tuple[float, float], palette) -> np.ndarray:
    """A tileable TILE x TILE layer of `count` overlapping leaves (ellipses `size` pixels long) over colour `base`."""
    canvas = np.full((TILE, TILE, 3), base, np.float32)
    for _ in range(count):
        x, y = rng.uniform(0, TILE, 2)
        long = rng.uniform(*size)
        axes = (int(16 * long), int(16 * long * rng.uniform(0.35, 0.6)))
        angle = rng.uniform(0, 180)
        colour = np.asarray(palette[rng.integers(len(palette))], float) * rng.uniform(0.75, 1.2)
        for dx, dy in _wrapped(TILE, x, y, long):
            centre = (int(16 * (x + dx)), int(16 * (y + dy)))
            cv2.ellipse(canvas, centre, axes, angle, 0, 360, colour.tolist(), -1, cv2.LINE_AA, 4)
            cv2.ellipse(canvas, centre, axes, angle, 0, 360, (0.55 * colour).tolist(), 1, cv2.LINE_AA, 4)
    return canvas


def _strokes(rng, canvas, count: int, length: tuple[float, float], spread: float, palette, upright=False) -> np.ndarray:
    """`count` thin strokes (needles, blades) `length` pixels long drawn over a tileable canvas; their angle is
    uniform within `spread` radians, around the tile's columns when `upright`."""
    canvas = canvas.copy()
    for _ in range(count):
        x, y = rng.uniform(0, TILE, 2)
        long = rng.uniform(*length)
        angle = rng.uniform(-spread, spread) + (np.pi / 2 if upright else 0.0)
        colour = (np.asarray(palette[rng.integers(len(palette))], float) * rng.uniform(0.7, 1.2)).tolist()
        dx, dy = long * math.cos(angle), long * math.sin(angle)
        for ox, oy in _wrapped(TILE, x, y, long):
            p0, p1 = (int(16 * (x + ox)), int(16 * (y + oy))), (int(16 * (x + ox + dx)), int(16 * (y + oy + dy)))
            cv2.line(canvas, p0, p1, colour, 1, cv2.LINE_AA, 4)
    return canvas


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


def render(world: World, camera: CameraInfo, T_world_camera: Pose, rng: np.random.Generator | None = None, t: float = 0.0,
           with_depth: bool = False):
    """Ray-cast one view at time `t` (s): (RGB uint8 H x W x 3, label uint8 H x W, class id int8 H x W), and with
    `with_depth` the range along each pixel's unit ray (float32 H x W, m; inf: sky).

    `rng` adds sensor noise; without it the image is noise-free. Only a world whose light
    drifts (meadow) looks different at another time.
    """
    h, w = camera.height, camera.width
    light = world.light
    d = _rotate(_rays(camera.K.tobytes(), w, h), T_world_camera.rotation)
    o = T_world_camera.translation
    n = h * w
    depth = np.full(n, np.inf)
    cls: np.ndarray = np.full(n, SKY, np.int8)
    tex_u, tex_v = np.zeros(n), np.zeros(n)
    shade, incidence = np.ones(n), np.ones(n)  # brightness; |cos| of the angle between ray and surface normal
    cosine = np.full(n, SUN[2])  # of the angle between surface normal and sun, clipped at 0

    down = d[:, 2] < -1e-9
    t_ground = -o[2] / d[down, 2]
    hit = o + t_ground[:, None] * d[down]
    fields = world.sample(hit[:, :2])
    depth[down], cls[down] = t_ground, world.classify(fields)
    tex_u[down], tex_v[down] = hit[:, 0], hit[:, 1]
    shade[down] = 1.0 + 0.12 * fields[:, -1]  # the ground is lit as in the reference (SUN[2])
    incidence[down] = -d[down, 2]

    T_camera_world = T_world_camera.inverse()
    view = min(VIEW_DISTANCE, 5 * light.haze)  # beyond 5 haze distances, 99 % is haze
    for group in world.obstacles:
        hit_fn = _HIT[group.shape]
        for obj in group.rows[_in_view(group.shape, group.rows, T_camera_world, camera, min(view, group.visible))]:
            idx = _screen_box(_corners(group.shape, obj), T_camera_world, camera)
            if idx is None:
                continue
            with np.errstate(invalid="ignore", divide="ignore"):  # rays that miss carry inf / nan
                t_hit, normal, tu, tv = hit_fn(o, d[idx], obj)
            closer = t_hit < depth[idx]
            sel, normal = idx[closer], normal[closer]
            depth[sel], cls[sel], tex_u[sel], tex_v[sel] = t_hit[closer], group.cls, tu[closer], tv[closer]
            incidence[sel] = np.abs((d[sel] * normal).sum(1))
            cosine[sel] = np.maximum(_rotate(normal, SUN[None])[:, 0], 0.0)
            lit = AMBIENT + DIFFUSE * cosine[sel]
            shade[sel] = obj[-1] * lit / (AMBIENT + DIFFUSE * SUN[2])
    if light.varies:
        solid = np.flatnonzero(cls != SKY)
        shade[solid] *= light.relight(o + depth[solid, None] * d[solid], cosine[solid], t)

    footprint = depth / (math.sqrt(camera.K[0, 0] * camera.K[1, 1]) * np.sqrt(np.maximum(incidence, 0.05)))
    colour = np.zeros((n, 3), np.float32)
    for kind, material in materials(world.family).items():
        sel = np.flatnonzero(cls == kind)
        if len(sel):
            colour[sel] = _texture(material, tex_u[sel], tex_v[sel], footprint[sel])
    haze = (1.0 - np.exp(-depth / light.haze))[:, None]
    colour = colour * shade[:, None] * (1 - haze) + haze * light.fog

    sky = cls == SKY
    if sky.any():
        up = np.clip(d[sky, 2], 0.0, 1.0)
        gradient = light.horizon + (light.zenith - light.horizon) * np.sqrt(up)[:, None]
        if light.clouds:
            reach = 500.0 / np.maximum(up, 0.02)  # clouds on a plane 500 m up, drifting with the wind
            cloud = _remap(_clouds(), (o[0] + reach * d[sky, 0] - light.wind[0] * t) / 15.0,
                           (o[1] + reach * d[sky, 1] - light.wind[1] * t) / 15.0, cv2.BORDER_WRAP)
            cloud = cloud.reshape(-1, 1) * np.clip(up * 8.0, 0.0, 1.0)[:, None]
            gradient = gradient * (1 - cloud) + CLOUD * cloud
        colour[sky] = gradient
    if rng is not None:
        colour += 1.5 * rng.standard_normal(colour.shape, dtype=np.float32)
    image = np.clip(colour + 0.5, 0, 255).astype(np.uint8).reshape(h, w, 3)
    cls = cls.reshape(h, w)
    if with_depth:
        return image, LABELS[cls], cls, depth.reshape(h, w).astype(np.float32)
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


def _corners(shape: str, obj: np.ndarray) -> np.ndarray:
    """The 8 corners of an obstacle's bounding box, corner 4i + 2j + k at (x_i, y_j, z_k)."""
    if shape == "pillar":
        x, y, r, height = obj[:4]
        lo, hi = (x - r, y - r, 0.0), (x + r, y + r, height)
    elif shape == "ellipsoid":
        x, y, z, r, rz = obj[:5]
        lo, hi = (x - r, y - r, max(z - rz, 0.0)), (x + r, y + r, z + rz)
    else:  # an oriented box: a box's own, a log's around it
        if shape == "box":
            x, y, yaw, length, thick, height = obj[:6]
            z0, z1 = 0.0, height
        else:
            x, y, z, yaw, length, r = obj[:6]
            thick, z0, z1 = 2 * r, max(z - r, 0.0), z + r
        c, s = math.cos(yaw), math.sin(yaw)
        ends = [(x + a * c - b * s, y + a * s + b * c) for a in (-length / 2, length / 2) for b in (-thick / 2, thick / 2)]
        return np.array([(ex, ey, z) for ex, ey in ends for z in (z0, z1)])
    return np.array([(a, b, c) for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])])


def _bounds(shape: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (N x 3) and radii of the obstacles' bounding spheres."""
    if shape == "pillar":
        return np.c_[rows[:, :2], rows[:, 3] / 2], np.hypot(rows[:, 2], rows[:, 3] / 2)
    if shape == "ellipsoid":
        return rows[:, :3], np.maximum(rows[:, 3], rows[:, 4])
    if shape == "box":
        return np.c_[rows[:, :2], rows[:, 5] / 2], np.sqrt((rows[:, 3] / 2) ** 2 + (rows[:, 4] / 2) ** 2 + (rows[:, 5] / 2) ** 2)
    return rows[:, :3], np.hypot(rows[:, 4] / 2, rows[:, 5])


def _in_view(shape: str, rows: np.ndarray, T_camera_world: Pose, camera: CameraInfo, reach: float) -> np.ndarray:
    """Which obstacles' bounding spheres reach into the view frustum (with a 2-pixel margin)
    within `reach` metres. Rays cannot hit the others (or, beyond VIEW_DISTANCE, barely show
    them through the haze), so a frame costs the same however long the route is.
    """
    centre, radius = _bounds(shape, rows)
    x, y, z = T_camera_world.apply(centre).T
    (fx, _, cx), (_, fy, cy) = camera.K[0], camera.K[1]
    inside = (z + radius >= NEAR) & (z - radius <= reach)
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


def _hit_pillar(o, d, obj):
    x, y, r, height = obj[:4]
    ox, oy = o[0] - x, o[1] - y
    t = _first_root(d[:, 0] ** 2 + d[:, 1] ** 2, 2 * (d[:, 0] * ox + d[:, 1] * oy), ox * ox + oy * oy - r * r)
    z = o[2] + t * d[:, 2]
    t = np.where((z >= 0) & (z <= height), t, np.inf)
    nx, ny = (ox + t * d[:, 0]) / r, (oy + t * d[:, 1]) / r
    normal = np.column_stack([nx, ny, np.zeros_like(nx)])
    return t, normal, np.arctan2(ny, nx) * r, z


def _hit_ellipsoid(o, d, obj):
    centre, radii = np.array(obj[:3]), np.array([obj[3], obj[3], obj[4]])
    q, e = (o - centre) / radii, d / radii
    t = _first_root((e * e).sum(1), 2 * (e @ q), q @ q - 1.0)
    local = np.where(np.isfinite(t)[:, None], o - centre + t[:, None] * d, 0.0)
    normal = local / radii**2
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return t, normal, np.arctan2(local[:, 1], local[:, 0]) * obj[3], local[:, 2] + obj[2]


def _hit_box(o, d, obj):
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


def _hit_log(o, d, obj):
    """A lying cylinder with flat ends; texture u around it, v along it (as a pillar's bark)."""
    x, y, z, yaw, length, r = obj[:6]
    c, s = math.cos(yaw), math.sin(yaw)
    to_local = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])  # local x along the log
    lo = to_local @ (o - (x, y, z))
    ld = d @ to_local.T
    side = _first_root(ld[:, 1] ** 2 + ld[:, 2] ** 2, 2 * (ld[:, 1] * lo[1] + ld[:, 2] * lo[2]), lo[1] ** 2 + lo[2] ** 2 - r * r)
    side = np.where(np.abs(lo[0] + side * ld[:, 0]) <= length / 2, side, np.inf)
    end = (np.where(ld[:, 0] > 0, -length / 2, length / 2) - lo[0]) / ld[:, 0]  # the end that faces the ray
    p_end = lo + np.where(np.isfinite(end), end, 0.0)[:, None] * ld
    end = np.where((end > 0) & (p_end[:, 1] ** 2 + p_end[:, 2] ** 2 <= r * r), end, np.inf)
    on_end = end < side
    t = np.where(on_end, end, side)
    p = lo + np.where(np.isfinite(t), t, 0.0)[:, None] * ld
    local_normal = np.where(on_end[:, None], np.c_[-np.sign(ld[:, 0]), np.zeros((len(ld), 2))],
                            np.c_[np.zeros(len(ld)), p[:, 1:] / r])
    u = np.where(on_end, p[:, 1], np.arctan2(p[:, 2], p[:, 1]) * r)
    return t, local_normal @ to_local, u, np.where(on_end, p[:, 2], p[:, 0])


_HIT = {"pillar": _hit_pillar, "ellipsoid": _hit_ellipsoid, "box": _hit_box, "log": _hit_log}


# --- the robot -----------------------------------------------------------------------


def front_camera(width: int = 320, height: int = 240, *, focal=None, camera_height: float = 0.6,
                 pitch: float = 20.0) -> CameraInfo:
    """`camera_height` m up, 0.3 m ahead of the base, pitched `pitch` degrees down; focal lengths `focal` (fx or
    (fx, fy), pixels) default to 0.8 x width, about 64 degrees horizontal field of view."""
    return _camera("front", width, height, x=0.3, z=camera_height, yaw=0.0, pitch=pitch, focal=focal,
                   use_for_training=True)


def rear_camera(width: int = 320, height: int = 240, use_for_training: bool = False, *, focal=None,
                camera_height: float = 0.6, pitch: float = 20.0) -> CameraInfo:
    """The front camera mirrored, 0.3 m behind the base, looking back."""
    return _camera("rear", width, height, x=-0.3, z=camera_height, yaw=math.pi, pitch=pitch, focal=focal,
                   use_for_training=use_for_training)


def _camera(name, width, height, *, x, z, yaw, pitch, focal, use_for_training) -> CameraInfo:
    fx, fy = _optics(width, focal, z, pitch)
    K = np.array([[fx, 0, (width - 1) / 2], [0, fy, (height - 1) / 2], [0, 0, 1.0]])
    optical = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # columns: optical x, y, z in base axes
    pitch = math.radians(pitch)
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    tilt = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])  # +pitch turns forward (x) towards the ground
    turn = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = turn @ tilt @ optical
    m[:3, 3] = (x, 0.0, z)
    return CameraInfo(name=name, width=width, height=height, K=K, T_base_camera=Pose(m),
                      use_for_training=use_for_training)


def _optics(width: int, focal, camera_height: float, pitch: float) -> tuple[float, float]:
    """The focal lengths (fx, fy) of `focal` (None: 0.8 x width; a number; or two), after checking all three
    options; a value that cannot be a camera's is an InputError naming the option."""
    if not (math.isfinite(camera_height) and camera_height > 0):
        raise InputError(f"camera_height = {camera_height!r} (--camera-height): expected metres above the ground, > 0")
    if not (math.isfinite(pitch) and -90 < pitch < 90):
        raise InputError(f"pitch = {pitch!r} (--pitch): expected degrees down from level, between -90 and 90 (exclusive)")
    if focal is None:
        f = 0.8 * width
        return f, f
    values = np.atleast_1d(np.asarray(focal, float)).tolist()
    if len(values) not in (1, 2) or not all(math.isfinite(v) and v > 0 for v in values):
        raise InputError(f"focal = {focal!r} (--focal): expected a focal length > 0 in pixels, fx or fx,fy")
    return values[0], values[-1]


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
        nx, ny, nyaw, traction, vx, vy, wz = advance(world, x, y, yaw, traction, cmd_vx, cmd_wz, dt, rng)
        rows.append((t, x, y, yaw, vx, vy, wz, cmd_vx, 0.0, cmd_wz))
        x, y, yaw = nx, ny, nyaw
    return np.array(rows)


def advance(world: World, x: float, y: float, yaw: float, traction: float, cmd_vx: float, cmd_wz: float, dt: float,
            rng: np.random.Generator) -> tuple[float, float, float, float, float, float, float]:
    """One step of the robot's kinematics: the command times the traction under it (first-order lag of 0.15 s)
    plus noise; returns the new x, y, yaw, traction and the measured vx, vy, wz."""
    ground = traction_table(world.family)[world.terrain(np.array([[x, y]]))[0]]
    traction += (ground - traction) * min(1.0, dt / 0.15)
    vx, vy, wz = np.array([cmd_vx, 0.0, cmd_wz]) * traction + rng.normal(0.0, 0.02, 3)
    x += (vx * math.cos(yaw) - vy * math.sin(yaw)) * dt
    y += (vx * math.sin(yaw) + vy * math.cos(yaw)) * dt
    yaw += wz * dt
    return x, y, yaw, traction, vx, vy, wz


# --- the recording -------------------------------------------------------------------


def simulate(out: str | Path, *, world: str = "park", seed: int = 0, duration: float = 60.0,
             size: tuple[int, int] = (320, 240), focal=None, camera_height: float = 0.6, pitch: float = 20.0,
             fps: float = 10.0, rate: float = 50.0, speed: float = 1.0, rear: str | None = None, heldout: int = 24,
             progress: bool = False) -> Path:
    """Write a recording of a demonstration in a world of family `world` to `out`, and `heldout` labelled unseen
    views to out/heldout/ with the world's class table (heldout/classes.yaml).

    `focal`: fx or (fx, fy) in pixels at `size` (default 0.8 x width); `camera_height` in
    metres, `pitch` in degrees down. `rear`: None (front camera only), "infer" (a rear
    camera, inference only) or "train" (a rear camera also used for training). `rate`
    must be a whole multiple of `fps`. `progress`: a progress bar over the frames.
    """
    out = Path(out)
    width, height = size
    step = rate / fps
    kind = family(world)
    if not (duration > 0 and speed > 0 and fps > 0 and abs(step - round(step)) < 1e-9 and step >= 1):
        raise InputError(f"simulate: duration = {duration}, speed = {speed}, fps = {fps}, rate = {rate}: "
                         "expected duration, speed, fps > 0 and rate a whole multiple of fps")
    if width < 32 or height < 24 or heldout < 0 or seed < 0:
        raise InputError(f"simulate: size = {width}x{height}, heldout = {heldout}, seed = {seed}: expected at least "
                         "32x24, heldout >= 0 and seed >= 0")
    if rear not in (None, "infer", "train"):
        raise InputError(f"simulate: rear = {rear!r}; expected None, 'infer' or 'train'")
    optics = dict(focal=focal, camera_height=camera_height, pitch=pitch)
    cameras = [front_camera(width, height, **optics)]
    if rear:
        cameras.append(rear_camera(width, height, use_for_training=rear == "train", **optics))
    scene = make_world(seed, speed * duration, world)
    states = drive(scene, duration, rate, speed, np.random.default_rng([seed, 1]))
    frames = len(range(0, len(states), round(step))) * len(cameras)
    with tqdm(total=frames + heldout, desc=f"sim {world}", unit="view", disable=not progress, leave=False) as bar:
        with RecordingWriter(out, robot=ROBOT, cameras=cameras, extra_columns=("wz", "cmd_wz")) as writer:
            for k, (t, x, y, yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz) in enumerate(states):
                pose = base_pose(x, y, yaw)
                writer.add_state(RobotState(t=t, T_world_base=pose, v=(vx, vy), cmd=(cmd_vx, cmd_vy),
                                            extra={"wz": wz, "cmd_wz": cmd_wz}))
                if k % round(step):
                    continue
                for c, camera in enumerate(cameras):
                    image, label, _ = render(scene, camera, pose @ camera.T_base_camera,
                                             np.random.default_rng([seed, 2, c, k]), t)
                    writer.add_frame(camera.name, t, image)
                    writer.add_label(camera.name, t, label)
                    bar.update()
        _write_heldout(scene, cameras[0], out / "heldout", heldout, np.random.default_rng([seed, 3]),
                       np.random.default_rng([seed, 5]), duration, bar.update)
    (out / "heldout/classes.yaml").write_text(yaml.safe_dump({"world": world, "classes": kind.class_table()},
                                                             sort_keys=False))
    return out


def parse_size(text: str) -> tuple[int, int]:
    """'320x240' -> (320, 240)."""
    width, sep, height = text.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise InputError(f"size '{text}': expected WIDTHxHEIGHT in pixels, e.g. 320x240")
    return int(width), int(height)


def parse_focal(text: str) -> float | tuple[float, float]:
    """'256' -> 256.0, '256,240' -> (256.0, 240.0); the values are checked by `simulate`."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (1, 2):
        raise InputError(f"focal '{text}': expected FX or FX,FY in pixels, e.g. 256 or 256,240")
    return values[0] if len(values) == 1 else (values[0], values[1])


def _footprints(world: World) -> np.ndarray:
    """x, y and ground radius of every obstacle, to keep held-out cameras off them."""
    columns = {"pillar": ([0, 1, 2], 1.0), "ellipsoid": ([0, 1, 3], 1.0), "box": ([0, 1, 3], 0.5), "log": ([0, 1, 4], 0.5)}
    return np.concatenate([np.zeros((0, 3))] + [g.rows[:, columns[g.shape][0]] * (1, 1, columns[g.shape][1])
                                                for g in world.obstacles])


def _write_heldout(world: World, camera: CameraInfo, folder: Path, count: int, rng: np.random.Generator,
                   clock: np.random.Generator, duration: float, advance=lambda: None) -> None:
    """Views from poses the demonstration never had: 2-7 m off the route, half of them facing a low-traction patch
    within 8 m, each at a random time of the drive (`clock`).

    Each view has its image, its label and its class ids (8-bit PNG, CLASS_NAMES order) under one stem.
    """
    images, labels, classes = folder / "images", folder / "labels", folder / "classes"
    images.mkdir(parents=True)
    labels.mkdir()
    classes.mkdir()
    obstacles = _footprints(world)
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
                                   np.random.default_rng([int(rng.integers(2**31)), 4]), clock.uniform(0.0, duration))
        if (label == LABEL_UNTRAVERSABLE).mean() < 0.03 or (label == LABEL_TRAVERSABLE).mean() < 0.15:
            continue  # a view for evaluation shows both kinds of ground truth
        name = f"{written:04d}.png"
        cv2.imwrite(str(images / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(labels / name), label)
        cv2.imwrite(str(classes / name), cls.astype(np.uint8))  # class ids, CLASS_NAMES order
        written += 1
        advance()
    if written < count:
        shutil.rmtree(folder)
        raise InputError(f"simulate: found only {written} of {count} held-out views showing both kinds of terrain")


def truth_grid(world: World) -> tuple[np.ndarray, np.ndarray]:
    """The ground truth on the terrain's 10 cm grid: class id per cell (obstacles over the ground) and the
    obstacle mask. Cell (r, c) is centred at origin + (c, r) * GRID; an obstacle covers the cells whose centre
    lies inside its outline on the ground (pillars and ellipsoids: a disc; boxes and logs: a rectangle)."""
    H, W = world.fields.shape[:2]
    cls = world.classify(world.fields.reshape(-1, world.fields.shape[2])).reshape(H, W)
    obstacle = np.zeros((H, W), bool)
    for group in world.obstacles:
        for row in group.rows:
            if group.shape in ("pillar", "ellipsoid"):
                x, y, r = row[0], row[1], row[2] if group.shape == "pillar" else row[3]
                half, yaw, length, width = r, 0.0, 0.0, 0.0
            else:
                x, y = row[0], row[1]
                yaw, length, width = (row[2], row[3], row[4]) if group.shape == "box" else (row[3], row[4], 2 * row[5])
                half = 0.5 * math.hypot(length, width)
            c0, c1 = (np.array([x - half, x + half]) - world.origin[0]) / GRID
            r0, r1 = (np.array([y - half, y + half]) - world.origin[1]) / GRID
            rs = np.arange(max(0, int(math.floor(r0))), min(H, int(math.ceil(r1)) + 1))
            cs = np.arange(max(0, int(math.floor(c0))), min(W, int(math.ceil(c1)) + 1))
            if not len(rs) or not len(cs):
                continue
            px = world.origin[0] + cs[None, :] * GRID - x
            py = world.origin[1] + rs[:, None] * GRID - y
            if group.shape in ("pillar", "ellipsoid"):
                inside = px * px + py * py <= half * half
            else:
                along = px * math.cos(yaw) + py * math.sin(yaw)
                across = -px * math.sin(yaw) + py * math.cos(yaw)
                inside = (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)
            obstacle[np.ix_(rs, cs)] |= inside
            cls[np.ix_(rs, cs)] = np.where(inside, group.cls, cls[np.ix_(rs, cs)])
    return cls, obstacle
