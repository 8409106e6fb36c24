"""The built-in mapper, planner and follower (docs/navigation.md) on real renders and real grids."""

import dataclasses
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from wvn_plugins import GridMap
from wvn_plugins.data import sim
from wvn_plugins.runtime.navigate import Scene
from wvn_builtins.followers.pure_pursuit import PurePursuit
from wvn_builtins.mappers.grid import GlobalGrid, LocalGrid
from wvn_builtins.planners.astar import AStar
from wvn_builtins.planners.dwa import DWA


def test_the_navigation_plugins_import_without_torch():
    code = ("import sys, wvn_builtins.mappers.grid, wvn_builtins.planners.astar, wvn_builtins.planners.dwa, "
            "wvn_builtins.followers.pure_pursuit\n"
            "assert 'torch' not in sys.modules, sorted(m for m in sys.modules if m.startswith('torch'))[:3]")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


@pytest.fixture(scope="module")
def scene():
    return Scene.make("park", 0, 30.0)


def oracle_pixels(scene, pose, camera):
    """Render one view; the ground truth's traversability per pixel (traction; obstacles 0; sky no confidence)."""
    image, _, classes, depth = sim.render(scene.world, camera, pose @ camera.T_base_camera, None, 0.0, with_depth=True)
    table = np.nan_to_num(sim.traction_table("park"), nan=1.0)
    trav = np.clip(table[classes], 0, 1).astype(np.float32)
    trav[np.isin(classes, (sim.TRUNK, sim.BUSH, sim.WALL))] = 0.0
    conf = (classes != sim.SKY).astype(np.float32)
    return trav, conf, depth


def truth_at(scene, grid, rows, cols):
    return scene.truth_traversability()[scene.cell(grid.centres(rows, cols))]


@pytest.mark.parametrize("with_depth", [False, True])
def test_each_pixel_lands_in_the_cell_of_its_ground_truth(scene, with_depth):
    """Through K, T_base_camera and the pose: the fused map agrees with the ground truth under it (ground only
    without depth, obstacles too with it), for a robot facing the mud patch from 4 m."""
    mx, my = scene.world.mud[0]
    x, y, yaw = mx - 4.0, my, 0.0
    camera = sim.front_camera(160, 120)
    pose = sim.base_pose(x, y, yaw)
    trav, conf, depth = oracle_pixels(scene, pose, camera)
    mapper = LocalGrid(LocalGrid.Params(stride=2))
    if not with_depth:
        conf[trav == 0] = 0.0  # obstacles are not on the ground plane: leave them out
    mapper.update(0.0, pose, camera, trav, conf, depth if with_depth else None)
    grid = mapper.map(0.0, (x, y, yaw))
    rows, cols = np.nonzero(grid.known)
    assert len(rows) > 500
    error = np.abs(grid.traversability[rows, cols] - truth_at(scene, grid, rows, cols))
    assert np.mean(error < 0.2) > 0.9, np.mean(error)
    # behind the robot nothing was seen: unknown stays unknown
    r, c = grid.cells([[x - 2.0, y]])
    assert np.isnan(grid.traversability[r[0], c[0]]) and grid.confidence[r[0], c[0]] == 0


def flat_view(value=0.7):
    camera = sim.front_camera(96, 72)
    trav = np.full((72, 96), value, np.float32)
    return camera, trav, np.ones_like(trav)


def test_the_local_window_moves_with_the_robot_and_keeps_what_stays_in_it():
    camera, trav, conf = flat_view()
    mapper = LocalGrid()
    mapper.update(0.0, sim.base_pose(0, 0, 0), camera, trav, conf)
    before = mapper.map(0.0, (0, 0, 0))
    seen = before.centres(*np.nonzero(before.known))
    after = mapper.map(0.0, (3.0, 0.5, 0))
    assert np.allclose(after.origin - before.origin, [3.0, 0.5])
    assert after.shape == before.shape == (120, 120)
    r, c = after.cells(seen)
    inside = after.inside(r, c)
    assert inside.any() and np.allclose(after.traversability[r[inside], c[inside]], 0.7, atol=1e-5)
    # driven 20 m away, the local window holds none of it; the global grid still does
    far = mapper.map(0.0, (20.0, 0.0, 0))
    assert not far.known.any()
    whole = GlobalGrid()
    whole.update(0.0, sim.base_pose(0, 0, 0), camera, trav, conf)
    kept = whole.map(0.0, (20.0, 0.0, 0))
    r, c = kept.cells(seen)
    assert kept.known[r, c].all()


def test_cells_fade_to_unknown_with_age_and_fusion_weights_by_confidence():
    camera, trav, conf = flat_view(0.2)
    mapper = LocalGrid(LocalGrid.Params(decay=5.0))
    pose = sim.base_pose(0, 0, 0)
    mapper.update(0.0, pose, camera, trav, conf)
    mapper.update(0.0, pose, camera, np.full_like(trav, 1.0), conf * 3.0 / 3.0 * 0.25)  # a weak contradiction
    grid = mapper.map(0.0, (0, 0, 0))
    known = grid.traversability[grid.known]
    assert np.allclose(known, (0.2 + 0.25 * 1.0) / 1.25, atol=1e-4)  # weighted by confidence
    assert grid.known.sum() == mapper.map(1.0, (0, 0, 0)).known.sum() > 0  # 1 s later still known
    assert not mapper.map(200.0, (0, 0, 0)).known.any()  # 40 decay times later: all unknown again


@pytest.mark.parametrize("K", [None, np.zeros((3, 3)), np.eye(2), np.full((3, 3), np.nan)])
def test_the_mapper_names_a_camera_without_intrinsics(K):
    camera = sim.front_camera(32, 24)
    trav = np.ones((24, 32), np.float32)
    with pytest.raises(ValueError, match=r"camera 'front' has no usable intrinsics: K = .*; expected a 3 x 3 pinhole matrix"):
        LocalGrid().update(0.0, sim.base_pose(0, 0, 0), dataclasses.replace(camera, K=K), trav, trav)


def grid_of(trav: np.ndarray, res=0.1) -> GridMap:
    conf = np.where(np.isnan(trav), 0.0, 1.0).astype(np.float32)
    return GridMap(origin=np.zeros(2), resolution=res, traversability=trav.astype(np.float32), confidence=conf)


def test_astar_goes_through_the_gap_of_a_wall_and_around_mud_clear_of_the_obstacles():
    trav = np.ones((100, 100), np.float32)  # 10 x 10 m of open ground
    trav[48:52, :] = 0.0  # a wall across at y = 4.8-5.2 m ...
    trav[48:52, 70:80] = 1.0  # ... with a 1 m gap at x = 7-8 m
    trav[20:40, 10:60] = 0.15  # mud on the straight line
    path = AStar().plan(grid_of(trav), (2.0, 1.0, 0.0), (2.0, 9.0))
    assert path is not None and np.allclose(path[-1], (2.0, 9.0))
    grid = grid_of(trav)
    r, c = grid.cells(path)
    assert (trav[r, c] > 0.5).all()  # never on the wall nor in the mud
    crossing = path[np.abs(path[:, 1] - 5.0) < 0.3]
    assert ((crossing[:, 0] > 7.0) & (crossing[:, 0] < 8.0)).all()  # through the gap
    assert np.min(np.hypot(*(path[:, None] - np.array([[6.95, 5.0], [8.05, 5.0]])[None]).transpose(2, 0, 1))) > 0.3


def test_astar_reports_an_enclosed_goal_as_unreachable_after_a_bounded_search():
    trav = np.ones((150, 150), np.float32)
    yy, xx = np.mgrid[0:150, 0:150]
    ring = np.abs(np.hypot(xx - 100, yy - 100) - 20) < 2  # a closed ring of obstacles 2 m around (10, 10)
    trav[ring] = 0.0
    begun = time.perf_counter()
    assert AStar().plan(grid_of(trav), (2.0, 2.0, 0.0), (10.0, 10.0)) is None
    assert time.perf_counter() - begun < 10.0
    assert AStar(AStar.Params(max_expansions=10)).plan(grid_of(np.ones((150, 150))), (1.0, 1.0, 0.0), (14.0, 14.0)) is None


def test_astar_heads_for_a_goal_off_the_map_through_the_map_edge():
    trav = np.full((60, 60), np.nan, np.float32)  # unknown 6 x 6 m
    path = AStar().plan(grid_of(trav), (3.0, 3.0, 0.0), (30.0, 3.0))
    assert path is not None and path[-1, 0] > 5.5 and abs(path[-1, 1] - 3.0) < 0.5


def test_pure_pursuit_keeps_to_its_limits_turns_in_place_and_slows_on_low_traversability():
    follower = PurePursuit(PurePursuit.Params(max_speed=1.0, max_turn_rate=0.8))
    open_ground = grid_of(np.ones((100, 100), np.float32))
    path = np.column_stack([np.linspace(1, 9, 50), np.full(50, 5.0)])
    v, w = follower.command(open_ground, (1.0, 5.0, 0.0), path)
    assert v == pytest.approx(1.0) and abs(w) < 1e-6
    v, w = follower.command(open_ground, (1.0, 5.0, math.pi), path)  # the path behind: turn on the spot
    assert v == 0.0 and abs(w) == pytest.approx(0.8)
    v, w = follower.command(open_ground, (1.0, 4.0, 0.0), path)  # off to the side: turn left, within the limit
    assert 0 < w <= 0.8 and 0 < v <= 1.0
    low = np.ones((100, 100), np.float32)
    low[:, 15:40] = 0.1
    slow, _ = follower.command(grid_of(low), (1.0, 5.0, 0.0), path)
    assert slow == pytest.approx(0.3 + 0.7 * 0.1, abs=1e-3)


def drive_on(grid: GridMap, planner, start, goal, limit=60.0) -> tuple[np.ndarray, bool]:
    """The planner at 2 Hz and pure pursuit at 10 Hz driving a unicycle at 50 Hz on a fixed map (no mapper, no slip):
    the trajectory and whether it got within 0.5 m of the goal."""
    follower = PurePursuit()
    (x, y, yaw), trajectory, path = start, [start[:2]], None
    for frame in range(int(limit * 10)):
        if math.hypot(goal[0] - x, goal[1] - y) <= 0.5:
            return np.array(trajectory), True
        if frame % 5 == 0:
            path = planner.plan(grid, (x, y, yaw), goal)
            assert path is not None
        v, w = follower.command(grid, (x, y, yaw), path)
        for _ in range(5):
            x, y, yaw = x + v * math.cos(yaw) * 0.02, y + v * math.sin(yaw) * 0.02, yaw + w * 0.02
            trajectory.append((x, y))
    return np.array(trajectory), False


def footprint_cells(grid: GridMap, trajectory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cells within 0.2 m (the footprint's half width) of a trajectory."""
    ring = 0.2 * np.stack([np.cos(a := np.linspace(0, 2 * np.pi, 12, endpoint=False)), np.sin(a)], -1)
    return grid.cells((trajectory[:, None] + np.vstack([[0, 0], ring])[None]).reshape(-1, 2))


def test_dwa_drives_to_the_goal_around_an_obstacle_and_clear_of_the_mud():
    trav = np.ones((100, 100), np.float32)  # 10 x 10 m of open ground
    trav[35:70, 45:55] = 0.0  # a 1 x 3.5 m block across the straight line from (1, 5) to (9, 5) ...
    trav[0:35, 40:60] = 0.15  # ... and mud on the shorter way round it (to the right, y < 3.5)
    grid = grid_of(trav)
    trajectory, reached = drive_on(grid, DWA(), (1.0, 5.0, 0.0), (9.0, 5.0))
    assert reached and len(trajectory) / 50 < 25  # about 13 m at up to 1 m/s: no dithering
    r, c = footprint_cells(grid, trajectory)
    assert (trav[r, c] == 1.0).all()  # neither the block nor the mud under the footprint
    assert trajectory[:, 1].max() > 7.0  # round the left, the longer way
    blind, reached = drive_on(grid, DWA(DWA.Params(trav_weight=0.0)), (1.0, 5.0, 0.0), (9.0, 5.0))
    r, c = grid.cells(blind)
    assert reached and (trav[r, c] == 0.15).any()  # mud costing as open ground: it takes the shorter way, through it


def test_dwa_returns_an_arc_from_the_robot_along_its_heading_ending_at_a_goal_within_reach():
    grid = grid_of(np.ones((100, 100), np.float32))
    path = DWA().plan(grid, (2.0, 2.0, 0.5), (8.0, 8.0))
    assert np.allclose(path[0], (2.0, 2.0))
    first = path[1] - path[0]
    assert math.atan2(first[1], first[0]) == pytest.approx(0.5, abs=1e-6)  # a rollout: it starts along the heading
    steps = np.hypot(*np.diff(path, axis=0).T)
    assert np.allclose(steps, steps[0]) and 1.5 < steps.sum() <= 2.5 + 1e-6  # constant speed, within the 2.5 s horizon
    near = DWA().plan(grid, (2.0, 2.0, 0.0), (3.0, 2.1))  # within reach: the arc stops at the goal
    assert np.allclose(near[-1], (3.0, 2.1)) and np.hypot(*np.diff(near, axis=0).T).sum() < 1.5
    enclosed = np.ones((100, 100), np.float32)
    enclosed[60:62, 60:80] = enclosed[78:80, 60:80] = enclosed[60:80, 60:62] = enclosed[60:80, 78:80] = 0.0
    assert DWA().plan(grid_of(enclosed), (2.0, 2.0, 0.0), (7.0, 7.0)) is None  # no guide path: no path


def test_dwa_keeps_the_footprint_out_of_a_gap_too_narrow_for_it_that_a_point_would_take():
    trav = np.ones((100, 100), np.float32)
    trav[:, 50:52] = 0.0  # a wall across at x = 5.0-5.2 m ...
    trav[48:51, 50:52] = 1.0  # ... with a 0.3 m gap at y = 4.8-5.1 m: the 0.4 m wide robot does not fit
    grid, pose, goal = grid_of(trav), (3.9, 4.95, 0.0), (8.0, 4.95)
    point = dict(inflation=0.0)  # the guide path (astar, no inflation) goes through the gap
    guide = AStar(AStar.Params(**point)).plan(grid, pose, goal)
    assert guide is not None and (np.abs(guide[:, 0] - 5.1) < 0.15).any()
    path = DWA(DWA.Params(**point)).plan(grid, pose, goal)
    r, c = footprint_cells(grid, path[path[:, 0] < 5.6])
    assert (trav[r, c] == 1.0).all()  # its rollout stops short of the wall or turns away
    thin = DWA(DWA.Params(**point, footprint_width=0.05, footprint_length=0.05)).plan(grid, pose, goal)
    assert thin[:, 0].max() > 5.3  # a robot thin enough goes through (the footprint is what kept it out)
    with pytest.raises(ValueError, match="min_speed = 2.0 must not exceed max_speed = 1.0"):
        DWA.Params(min_speed=2.0)
