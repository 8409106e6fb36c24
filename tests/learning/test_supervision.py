"""Supervision graph, mission graph, footprint reprojection and per-segment labels on synthetic walks."""

import io
import math

import numpy as np
import pytest
import torch

from wvn_builtins.scores.traction import TractionScore
from wvn_plugins.config import MissionConfig, SupervisionConfig, load_config
from wvn_plugins.core.errors import InputError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.learning.mission import GridIndex, MissionGraph
from wvn_plugins.learning.supervision import Footprint, SupervisionGraph
from wvn_plugins.core.types import CameraInfo, RobotInfo, RobotState, ScoredState, Segments
from wvn_plugins.learning.learner import Learner

from tests.support import scenes

WIDTH = 0.3
MAP = (120, 160)  # segment map resolution (height, width): the native 240 x 320 halved
CELL = 10  # square segments of 10 x 10 pixels


def camera_pose(height: float, pitch: float) -> Pose:
    """Optical frame `height` above the base, looking along the base's +x, pitched down."""
    c, s = math.cos(pitch), math.sin(pitch)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = (0, -1, 0), (-s, 0, -c), (c, 0, -s), (0, 0, height)
    return Pose(m)


FRONT = CameraInfo("front", 320, 240, np.array([[200.0, 0, 160], [0, 200, 120], [0, 0, 1]]), camera_pose(1.0, math.radians(30)))


def grid_segments(embedding_dim: int = 8, seed: int = 0) -> Segments:
    rows, cols = np.indices(MAP)
    ids = (rows // CELL) * (MAP[1] // CELL) + cols // CELL
    n = int(ids.max()) + 1
    return Segments(torch.from_numpy(ids), torch.randn(n, embedding_dim, generator=torch.Generator().manual_seed(seed)))


def base_at(x: float, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose.from_xyz_quat([x, y, z], [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)])


def image() -> np.ndarray:
    return np.zeros((*MAP, 3), np.uint8)


def mission_config(**changes) -> MissionConfig:
    """Frames come every 0.2 m: a d_mis just below keeps float rounding from skipping one."""
    return MissionConfig(**{"d_mis": 0.15, "reprojection_range": 10.0} | changes)


def walk(taus, step=0.1, config=None, base_height=0.0, images=True):
    """Walk along +x; a mission frame every 0.2 m (with its image, or none as live sends); footprints
    reprojected as they come."""
    supervision = SupervisionGraph(SupervisionConfig(d_sup=0.09, max_distance=3.0), WIDTH, base_height)
    mission = MissionGraph(config or mission_config())
    for i, tau in enumerate(taus):
        pose = base_at(step * i, z=base_height)
        for footprint in supervision.add(ScoredState(0.1 * i, pose, tau)):
            mission.reproject(footprint)
        if i % 2 == 0:
            mission.add(0.1 * i, FRONT, pose, image() if images else None, grid_segments(),
                        track=supervision.footprints)
    return supervision, mission


def ground_corners(node):
    """Ground points (x, y) of the 4 corners of every pixel of a node (H x W x 4 x 2), NaN above the horizon."""
    K_inv = np.linalg.inv(node.pinhole.K)
    T = node.pinhole.T_world_camera
    v, u = np.indices(node.pinhole.shape)
    out = []
    for du, dv in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]:
        pix = np.stack([u + du, v + dv, np.ones_like(u, dtype=float)], -1)
        rays = (pix @ K_inv.T) @ T.rotation.T
        s = -T.translation[2] / rays[..., 2]
        ground = T.translation + s[..., None] * rays
        ground[s <= 0] = np.nan
        out.append(ground[..., :2])
    return np.stack(out, axis=2)


def brute_force_labels(node):
    S, M = node.supervision, node.segments
    labels = np.zeros(len(node.labels))
    for n in range(len(labels)):
        painted = S[(M == n) & ~np.isnan(S)]
        labels[n] = painted.mean() if painted.size else 0.0
    return labels


@pytest.fixture(scope="module")
def good_bad_good():
    taus = [0.1 if 30 <= i <= 45 else 0.9 for i in range(61)]  # bad for x in [3.0, 4.5] m
    return walk(taus)


def strip_masks(node):
    """Pixels wholly on the walked strip (|y| < w/2, 0 < x < 6 m on the ground) and wholly off it."""
    corners = ground_corners(node)
    x, y = corners[..., 0], corners[..., 1]
    inside = np.all((np.abs(y) < WIDTH / 2) & (x > 0) & (x < 6.0), axis=2)
    outside = np.all(np.abs(y) > WIDTH / 2, axis=2) | np.all(x > 6.0, axis=2) | np.all(np.isnan(x), axis=2)
    return inside, outside, x


def test_straight_walk_paints_exactly_the_walked_strip(good_bad_good):
    _, mission = good_bad_good
    node = mission.nodes[5]  # camera above x = 1.0 m, looking along the walk
    S = node.supervision
    inside, outside, x = strip_masks(node)
    assert inside.sum() > 200
    assert not np.isnan(S[inside]).any()
    assert np.isnan(S[outside]).all()
    # quads take the lower score of their two nodes: bad between x = 2.9 and 4.6 m
    good = inside & (np.all(x < 2.9, axis=2) | np.all(x > 4.6, axis=2))
    bad = inside & np.all((x > 2.9) & (x < 4.6), axis=2)
    assert good.sum() > 50 and bad.sum() > 50
    assert np.all(S[good] == np.float32(0.9)) and np.all(S[bad] == np.float32(0.1))


def test_base_height_puts_the_footprint_on_the_ground():
    _, mission = walk([0.9] * 61, base_height=0.5)  # base frame 0.5 m up; camera 1 m above it
    for node in mission.nodes[:20:4]:
        inside, outside, _ = strip_masks(node)
        assert inside.sum() > 100
        assert not np.isnan(node.supervision[inside]).any() and np.isnan(node.supervision[outside]).all()
    sup = SupervisionGraph(SupervisionConfig(), WIDTH, base_height=0.5)
    sup.add(ScoredState(0.0, base_at(0, z=0.5), 1.0))
    (fp,) = sup.add(ScoredState(0.1, base_at(0.2, z=0.5), 1.0))
    np.testing.assert_allclose(fp.polygon[:, 2], 0.0)


def test_labels_are_the_mean_over_painted_pixels_and_zero_elsewhere(good_bad_good):
    _, mission = good_bad_good
    for node in mission.nodes[:20]:
        np.testing.assert_allclose(node.labels.numpy(), brute_force_labels(node), atol=1e-6)
    node = mission.nodes[5]
    labelled = node.labels.numpy() > 0
    painted = np.bincount(node.segments[~np.isnan(node.supervision)], minlength=len(labelled)) > 0
    np.testing.assert_array_equal(labelled, painted)
    assert 0 < labelled.sum() < 0.2 * len(labelled)  # only the segments under the strip
    assert node.labels.dtype == torch.float32 and node.embeddings.shape == (len(labelled), 8)
    labels = node.labels.numpy()
    assert labels.max() == pytest.approx(0.9) and labels[labelled].min() < 0.2


def test_valid_nodes_are_those_with_a_label(good_bad_good):
    _, mission = good_bad_good
    valid = [n.id for n in mission.nodes if (n.labels > 0).any()]
    assert mission.valid_ids == valid and len(valid) > 20
    assert [n.id for n in mission.valid_nodes()] == valid


def test_footprint_corners_and_tau_follow_the_base_pose():
    sup = SupervisionGraph(SupervisionConfig(d_sup=0.1), WIDTH)
    assert sup.add(ScoredState(0.0, base_at(1.0, 2.0, yaw=math.pi / 2), 0.8)) == []
    (fp,) = sup.add(ScoredState(1.0, base_at(1.0, 2.5, yaw=math.pi / 2), 0.6))
    # facing +y: the base's left (+y axis) points to world -x
    np.testing.assert_allclose(fp.polygon, [[0.85, 2.0, 0], [1.15, 2.0, 0], [1.15, 2.5, 0], [0.85, 2.5, 0]], atol=1e-12)
    assert fp.tau == 0.6 and fp.t == 1.0


def test_a_state_too_close_to_add_keeps_the_lower_tau():
    sup = SupervisionGraph(SupervisionConfig(d_sup=0.1), WIDTH)
    sup.add(ScoredState(0.0, base_at(0.0), 0.9))
    assert sup.add(ScoredState(0.1, base_at(0.05), 0.3)) == []  # stuck: too close to add
    assert sup.add(ScoredState(0.2, base_at(0.06), 0.7)) == []
    assert [n.tau for n in sup.nodes] == [0.3]
    (fp,) = sup.add(ScoredState(0.3, base_at(0.2), 0.9))
    assert fp.tau == 0.3


def test_distance_mode_keeps_the_last_max_distance_of_track():
    sup = SupervisionGraph(SupervisionConfig(mode="distance", d_sup=0.1, max_distance=1.0), WIDTH)
    for i in range(50):
        sup.add(ScoredState(float(i), base_at(0.25 * i), 1.0))
    xs = [n.T_world_base.translation[0] for n in sup.nodes]
    assert xs == pytest.approx([11.25, 11.5, 11.75, 12.0, 12.25])
    assert len(sup.footprints) == len(xs) - 1



def test_a_footprint_takes_the_lower_tau_of_its_nodes_or_as_the_release_the_newer_ones():
    for footprint_tau, expected in [("lower", [0.9, 0.2, 0.2]), ("newer", [0.9, 0.2, 0.7])]:
        sup = SupervisionGraph(SupervisionConfig(footprint_tau=footprint_tau), WIDTH)
        taus = []
        for i, tau in enumerate([0.9, 0.9, 0.2, 0.7]):
            taus += [fp.tau for fp in sup.add(ScoredState(float(i), base_at(0.2 * i), tau))]
        assert taus == expected


def test_the_straight_window_drops_the_oldest_nodes_only_while_they_lie_farther_than_max_distance():
    """Out 2.5 m and back on a parallel line 0.5 m over: along the track the oldest are 5 m behind, in
    a straight line they are back within 3 m, so the release's window stops trimming at them."""
    out = [(0.25 * i, 0.0) for i in range(11)]
    back = [(2.5 - 0.25 * i, 0.5) for i in range(11)]
    kept = {}
    for window in ("track", "straight"):
        sup = SupervisionGraph(SupervisionConfig(d_sup=0.1, max_distance=3.0, window=window), WIDTH)
        for i, (x, y) in enumerate(out + back):
            sup.add(ScoredState(float(i), base_at(x, y), 1.0))
        kept[window] = [n.t for n in sup.nodes]
        assert len(sup.footprints) == len(sup.nodes) - 1
    assert kept["straight"] == [float(i) for i in range(22)]
    assert kept["track"][0] > 8.0
    halfway = SupervisionGraph(SupervisionConfig(d_sup=0.1, max_distance=1.0, window="straight"), WIDTH)
    for i in range(50):
        halfway.add(ScoredState(float(i), base_at(0.25 * i), 1.0))
    assert [n.T_world_base.translation[0] for n in halfway.nodes] == pytest.approx([11.25, 11.5, 11.75, 12.0, 12.25])

def test_distance_mode_stays_bounded_on_a_tight_loop():
    sup = SupervisionGraph(SupervisionConfig(mode="distance", d_sup=0.1, max_distance=3.0), WIDTH)
    for i in range(500):  # circles of 0.5 m radius: every node stays within 1 m of the newest
        a = 0.25 * i
        sup.add(ScoredState(float(i), base_at(0.5 * math.cos(a), 0.5 * math.sin(a), yaw=a + math.pi / 2), 1.0))
    assert len(sup.nodes) <= 3.0 / 0.1 + 1


def test_ring_mode_keeps_n_sup_nodes():
    sup = SupervisionGraph(SupervisionConfig(mode="ring", d_sup=0.1, n_sup=5), WIDTH)
    for i in range(20):
        sup.add(ScoredState(float(i), base_at(0.5 * i), 1.0))
    assert [n.t for n in sup.nodes] == [15.0, 16.0, 17.0, 18.0, 19.0]
    assert len(sup.footprints) == 4


def square(x0, x1, tau, t=0.0):
    return Footprint(t, np.array([[x0, 0.15, 0], [x0, -0.15, 0], [x1, -0.15, 0], [x1, 0.15, 0]]), tau)


def one_node_graph():
    mission = MissionGraph(MissionConfig())
    mission.add(0.0, FRONT, base_at(0.0), image(), grid_segments())
    return mission


def test_overlapping_footprints_lower_tau_wins_in_either_order():
    a, b = square(1.0, 2.0, 0.8), square(1.5, 2.5, 0.3)
    first, second = one_node_graph(), one_node_graph()
    for fp in (a, b):
        first.reproject(fp)
    for fp in (b, a):
        second.reproject(fp)
    S1, S2 = first.nodes[0].supervision, second.nodes[0].supervision
    np.testing.assert_array_equal(S1, S2)
    np.testing.assert_array_equal(first.nodes[0].labels, second.nodes[0].labels)
    alone = one_node_graph()
    alone.reproject(a)
    only_a = ~np.isnan(alone.nodes[0].supervision)
    assert set(np.unique(S1[only_a])) == {np.float32(0.3), np.float32(0.8)}
    assert second.reproject(a) == 0  # painting a higher tau over a lower one changes nothing


def test_footprints_behind_or_beside_the_camera_paint_nothing():
    mission = one_node_graph()
    assert mission.reproject(square(-3.0, -1.0, 0.5)) == 0  # behind
    side = Footprint(0.0, square(1.0, 2.0, 0.5).polygon + [0, 8.0, 0], 0.5)
    assert mission.reproject(side) == 0  # out of view
    assert mission.reproject(square(-0.5, 2.0, 0.5)) == 1  # partly behind: clipped, still painted
    assert mission.valid_ids == [0]


def test_mission_nodes_are_added_per_d_mis_of_camera_motion_per_camera():
    rear = CameraInfo("rear", 320, 240, FRONT.K, base_at(-0.5, yaw=math.pi) @ camera_pose(1.0, 0.5))
    mission = MissionGraph(MissionConfig(d_mis=0.2))
    added = []
    for i in range(10):
        for camera in (FRONT, rear):
            added.append(mission.add(0.1 * i, camera, base_at(0.15 * i), image(), grid_segments()) is not None)
    assert added == [True, True] + [False, False, True, True] * 4 + [False, False]
    node = mission.nodes[0]
    np.testing.assert_allclose(node.pinhole.K, [[100, 0, 79.75], [0, 100, 59.75], [0, 0, 1]])
    np.testing.assert_allclose(node.pinhole.T_world_camera.matrix, FRONT.T_base_camera.matrix)



def test_with_spacing_base_one_graph_takes_the_first_camera_once_the_base_moved_d_mis():
    rear = CameraInfo("rear", 320, 240, FRONT.K, base_at(-0.5, yaw=math.pi) @ camera_pose(1.0, 0.5))
    mission = MissionGraph(MissionConfig(d_mis=0.2, spacing="base"))
    added = []
    for i in range(10):
        for camera in (FRONT, rear):
            added.append(mission.add(0.1 * i, camera, base_at(0.15 * i), image(), grid_segments()) is not None)
    assert added == [True, False] + [False, False, True, False] * 4 + [False, False]
    np.testing.assert_allclose([n.base_position[0] for n in mission.nodes], [0.0, 0.3, 0.6, 0.9, 1.2])
    restored = MissionGraph.from_state_dict(torch.load(_saved(mission), weights_only=True), mission.config)
    assert restored.add(1.0, rear, base_at(1.35), image(), grid_segments()) is None
    assert restored.add(1.1, rear, base_at(1.45), image(), grid_segments()) is not None


def _saved(mission) -> io.BytesIO:
    buffer = io.BytesIO()
    torch.save(mission.state_dict(), buffer)
    buffer.seek(0)
    return buffer


def test_reprojection_from_the_newest_node_paints_the_nodes_within_range_along_the_graph():
    """Release: footprints go to the nodes up to reprojection_range behind the newest along the graph,
    never into the newest itself, and a new node gets none of the track it sees."""
    taus = [0.9] * 61
    _, near = walk(taus, config=mission_config(reprojection_range=1.0, reprojection_from="newest_node"))
    _, far = walk(taus)  # footprint mode, 10 m
    first = near.nodes[0]
    _, _, x = strip_masks(first)
    painted = ~np.isnan(first.supervision)
    # node 0 (x = 0) is in reach while the newest node is 0.2..1.0 m on: footprints up to x = 1.2 m
    nearest_corner = np.nanmin(x[painted], axis=1)  # a painted pixel sees the ground at all four corners
    assert painted.sum() > 100 and 1.1 < nearest_corner.max() < 1.2
    assert np.nanmax(x[~np.isnan(far.nodes[0].supervision)]) > 3.0
    assert all(not np.isnan(node.supervision).all() for node in near.nodes[:-3])
    for reprojection_from, painted in [("footprint", True), ("newest_node", False)]:
        mission = MissionGraph(MissionConfig(reprojection_from=reprojection_from))
        node = mission.add(0.0, FRONT, base_at(0.0), image(), grid_segments(), track=[square(1.0, 2.0, 0.5)])
        assert (not np.isnan(node.supervision).all()) == painted

def test_images_are_released_after_their_age_and_labels_stay_exact():
    taus = [0.9] * 40
    _, kept = walk(taus, config=mission_config(image_max_age=None))
    _, freed = walk(taus, config=mission_config(image_max_age=1.0))
    newest = freed.nodes[-1].t
    for a, b in zip(kept.nodes, freed.nodes):
        assert a.image is not None
        assert (b.image is None) == (newest - b.t > 1.0)
        assert b.packed == (b.image is None)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.supervision, b.supervision)
        np.testing.assert_array_equal(a.segments, b.segments)
    old = freed.nodes[0]
    assert old.segments.dtype == np.int16
    assert old.nbytes < 0.25 * kept.nodes[0].nbytes
    # a released node still takes new footprints (the robot came back)
    late = square(1.0, 1.3, 0.2)
    assert kept.reproject(late) == freed.reproject(late) > 0
    np.testing.assert_array_equal(kept.nodes[0].labels, freed.nodes[0].labels)



def test_nodes_without_an_image_have_their_maps_compressed_with_age_too():
    """The live learner gets no images (send_images=False): its nodes' maps were never compressed, so every
    node kept ~450 KB at 320 x 240 and a live mission grew ten times as fast as a replayed one."""
    taus = [0.9] * 40
    _, replayed = walk(taus, config=mission_config(image_max_age=1.0))
    _, live = walk(taus, config=mission_config(image_max_age=1.0), images=False)
    newest = live.nodes[-1].t
    for a, b in zip(replayed.nodes, live.nodes):
        assert b.image is None
        assert b.packed == a.packed == (newest - b.t > 1.0)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.supervision, b.supervision)
        np.testing.assert_array_equal(a.segments, b.segments)
    old = [node for node in live.nodes if node.packed]
    assert len(old) >= 5 and sum(n.nbytes for n in old) == sum(n.nbytes for n in replayed.nodes[:len(old)])
    _, kept = walk(taus, config=mission_config(image_max_age=None), images=False)  # nothing ever compressed
    assert all(b.nbytes < 0.25 * k.nbytes for b, k in zip(old, kept.nodes))

def test_grid_index_returns_exactly_what_a_brute_force_scan_returns():
    rng = np.random.default_rng(0)
    points = rng.uniform(-40, 40, (4000, 3)) * [1, 1, 0.05]
    index = GridIndex(3.0)
    assert [index.add(p) for p in points] == list(range(len(points)))
    for query in rng.uniform(-45, 45, (200, 3)) * [1, 1, 0.05]:
        for radius in (3.0, 1.2):
            brute = np.flatnonzero(np.linalg.norm(points - query, axis=1) <= radius).tolist()
            assert index.query(query, radius) == brute


def test_mission_nodes_in_range_match_a_brute_force_scan(good_bad_good):
    _, mission = good_bad_good
    short = MissionGraph.from_state_dict(mission.state_dict(), MissionConfig(reprojection_range=1.0))
    cams = np.array([n.pinhole.T_world_camera.translation for n in short.nodes])
    for x in np.linspace(-1, 7, 33):
        point = np.array([x, 0.3, 0.0])
        assert short.nodes_in_range(point) == np.flatnonzero(np.linalg.norm(cams - point, axis=1) <= 1.0).tolist()


def test_mission_graph_round_trips_through_a_weights_only_checkpoint():
    taus = [0.9] * 20 + [0.2] * 10
    config = mission_config(image_max_age=1.0)
    sup, mission = walk(taus, config=config)
    buffer = io.BytesIO()
    torch.save({"mission": mission.state_dict(), "supervision": sup.state_dict()}, buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    loaded = MissionGraph.from_state_dict(state["mission"], config)
    sup2 = SupervisionGraph.from_state_dict(state["supervision"], sup.config, WIDTH)
    assert len(loaded) == len(mission) and loaded.valid_ids == mission.valid_ids
    for a, b in zip(mission.nodes, loaded.nodes):
        assert (a.t, a.camera, a.packed) == (b.t, b.camera, b.packed)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.embeddings, b.embeddings)
        np.testing.assert_array_equal(a.supervision, b.supervision)
        np.testing.assert_array_equal(a.segments, b.segments)
        assert (a.image is None) == (b.image is None)
        np.testing.assert_array_equal(a.pinhole.K, b.pinhole.K)
    assert [fp.tau for fp in sup2.footprints] == [fp.tau for fp in sup.footprints]
    # both go on identically
    for graph, track in ((mission, sup), (loaded, sup2)):
        for fp in track.add(ScoredState(10.0, base_at(3.1), 0.05)):
            graph.reproject(fp)
    for a, b in zip(mission.nodes, loaded.nodes):
        np.testing.assert_array_equal(a.labels, b.labels)


def test_traction_score_drives_the_labels_end_to_end():
    """Robot commanded at 1 m/s; between x = 3 and 4.5 m it only makes 0.05 m/s: low labels there."""
    score = TractionScore()
    sup = SupervisionGraph(SupervisionConfig(), WIDTH)
    mission = MissionGraph(MissionConfig())
    x, t, dt = 0.0, 0.0, 0.02
    last_frame = -1.0
    while x < 6.0:
        v = 0.05 if 3.0 <= x <= 4.5 else 1.0
        for scored in score.update(RobotState(t, base_at(x), v=(v, 0.0), cmd=(1.0, 0.0))):
            for fp in sup.add(scored):
                mission.reproject(fp)
        if t - last_frame >= 0.1:
            mission.add(t, FRONT, base_at(x), image(), grid_segments(), track=sup.footprints)
            last_frame = t
        x, t = x + v * dt, t + dt
    node = mission.nodes[-1]
    assert node.pinhole.T_world_camera.translation[0] > 5.0  # nodes kept being added
    looking_at_bad = [n for n in mission.nodes if 2.0 < n.pinhole.T_world_camera.translation[0] < 2.5]
    assert looking_at_bad
    for n in looking_at_bad:
        painted = ~np.isnan(n.supervision)
        corners = ground_corners(n)[..., 0]
        near_bad = painted & np.all((corners > 3.6) & (corners < 4.4), axis=2)
        near_good = painted & np.all((corners > 0) & (corners < 2.8), axis=2)
        assert near_bad.any() and np.all(n.supervision[near_bad] < 0.2)
        assert not near_good.any() or np.all(n.supervision[near_good] > 0.9)


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(segments=Segments(torch.full(MAP, 7), torch.zeros(3, 8))), "segment ids span 7..7 but there are 3 embeddings"),
        (dict(segments=Segments(torch.zeros(MAP, dtype=torch.long), torch.zeros(3))), "expected H x W ids and N x E"),
        (dict(img=np.zeros((224, 224, 3), np.uint8)), r"image of shape \(224, 224, 3\) but segment map of shape \(120, 160\)"),
        (dict(segments=Segments(torch.zeros(MAP, dtype=torch.long), torch.full((1, 8), math.nan))), "NaN or infinite"),
        (dict(camera=CameraInfo("bad", 320, 240, np.array([[0.0, 0, 160], [0, 200, 120], [0, 0, 1]]), FRONT.T_base_camera)), "fx = 0.0"),
    ],
)
def test_bad_frames_are_rejected_naming_what_is_wrong(change, words):
    args = dict(camera=FRONT, img=image(), segments=grid_segments()) | change
    with pytest.raises(InputError, match=words) as info:
        MissionGraph(MissionConfig()).add(2.5, args["camera"], base_at(0), args["img"], args["segments"])
    assert "t = 2.5 s" in str(info.value) or "K" in str(info.value)


def test_bad_scored_states_are_rejected():
    sup = SupervisionGraph(SupervisionConfig(), WIDTH)
    sup.add(ScoredState(1.0, base_at(0), 0.5))
    with pytest.raises(InputError, match=r"t = 0.5 s comes after one at t = 1.0 s"):
        sup.add(ScoredState(0.5, base_at(1), 0.5))
    with pytest.raises(InputError, match=r"tau = nan at t = 2.0 s is outside \[0, 1\]"):
        sup.add(ScoredState(2.0, base_at(1), math.nan))
    with pytest.raises(InputError, match="footprint_width = 0.0"):
        SupervisionGraph(SupervisionConfig(), 0.0)
    with pytest.raises(InputError, match="zero norm"):
        base_at(0.0) @ Pose.from_xyz_quat([0, 0, 0], [0, 0, 0, 0], what="states.csv row 4")


def walked_strip(*overrides: str) -> Learner:
    """A learner of the offline preset (48 x 48 maps) that walked 6 m along the scene's strip (4:3 camera)."""
    config = load_config("offline", ["image_size=[48, 48]", *overrides])
    learner = Learner(config, RobotInfo(0.6, 0.8), {"front": scenes.camera()}, 4, TractionScore())
    one_segment = Segments(torch.zeros((48, 48), dtype=torch.int64), torch.zeros(1, 4))
    for i in range(120):
        pose = base_at(0.05 * i)
        learner.add_state(RobotState(0.05 * i, pose, v=(1.0, 0.0), cmd=(1.0, 0.0)))
        if i % 4 == 0:
            learner.add_frame(0.05 * i, "front", pose, None, one_segment)
    return learner


def painted_strip(image_resize: str):
    """Walk the strip: mean painted row, column and row width."""
    learner = walked_strip(f"image_resize={image_resize}")
    rows, cols, widths = [], [], []
    for node in learner.mission.nodes:
        painted = ~np.isnan(node.supervision)
        if painted.any():
            r, c = np.nonzero(painted)
            rows.append(r.mean()), cols.append(c.mean()), widths.append(painted[painted.any(1)].sum(1).mean())
    return np.mean(rows), np.mean(cols), np.mean(widths)


def test_a_cropped_view_keeps_the_footprints_where_the_camera_sees_them():
    """The walked strip is centred in the 128 x 96 view; the crop keeps its middle 96 x 96 and so widens it by 4/3."""
    row_squash, col_squash, width_squash = painted_strip("squash")
    row_crop, col_crop, width_crop = painted_strip("crop")
    assert abs(col_squash - 23.5) < 0.5 and abs(col_crop - 23.5) < 0.5
    assert abs(row_crop - row_squash) < 0.2  # both halve the rows
    assert width_crop / width_squash == pytest.approx(128 / 96, rel=0.03)


def test_the_learner_counts_training_steps_skipped_for_a_loss_that_is_not_finite():
    learner = walked_strip("learning.min_valid_nodes=0")
    assert learner.mission.valid_nodes()
    with torch.no_grad():
        next(learner.model.parameters())[0, 0] = float("nan")  # e.g. a broken model file: every loss is NaN
    assert learner.train_until(6.0) == []
    assert learner.skipped["non_finite_loss"] == learner.trainer.non_finite_steps > 0
    assert learner.trainer.steps == 0
