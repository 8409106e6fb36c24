"""A sampling-based local planner (DWA-like): constant (v, omega) commands rolled out on the map's cost.

Every pair of `speeds` forward speeds in [min_speed, max_speed] and `turn_rates` turn rates
in [-max_turn_rate, max_turn_rate] is rolled out as a unicycle for `horizon` seconds in
steps of `dt`. A rollout is dropped when the robot's rectangular footprint (outline
points at most a planning cell apart) touches an obstacle cell at any step after the
first. The others are scored, each ending where it first comes within one planning cell
of the goal, by
    the extra cost of the ground it crosses (astar's cost per metre from traversability,
    confidence, unknown cells and the obstacles' inflation, less open ground's 1, x the metres)
  + path_weight x the distance from its end to the guide path
  + the guide path's length from the point nearest that end to the goal,
where the guide path is astar's plan on the same map and cost (the goal term: it leads
around obstacles a 2.5 s horizon cannot see past). The path returned is the best rollout,
the robot's position first: the arc the follower drives. When astar finds no path there
is none (None); when every rollout hits an obstacle, the guide path is returned, so that
the follower can turn on the spot or back out along it.

The window is the whole velocity range, not a dynamic window around the current
velocity: a planner is given the pose only (the follower's acceleration is the kinematics').
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field, model_validator

from wvn_plugins import hookimpl

from .astar import AStar


class DWA(AStar):
    """Sampled (v, omega) rollouts scored on the map's cost, the footprint checked, led by an astar guide path."""

    name = "dwa"

    class Params(AStar.Params):  # astar's fields: the cost of the ground and the guide path's search
        max_speed: float = Field(1.0, gt=0, description="fastest sampled forward speed, m/s")
        min_speed: float = Field(0.2, gt=0, description="slowest sampled forward speed, m/s (turning on the spot is the follower's)")
        max_turn_rate: float = Field(1.0, gt=0, description="sampled turn rates span +- this, rad/s")
        speeds: int = Field(5, ge=1, le=50, description="forward speeds sampled")
        turn_rates: int = Field(15, ge=1, le=101, description="turn rates sampled (odd: straight ahead is one)")
        horizon: float = Field(2.5, gt=0, le=20, description="seconds each command is rolled out")
        dt: float = Field(0.1, gt=0, le=1, description="rollout step, s")
        path_weight: float = Field(2.0, ge=0, description="cost per metre that a rollout's end lies off the guide path")
        footprint_length: float = Field(0.8, gt=0, description="the robot's length, m (centred on the base)")
        footprint_width: float = Field(0.4, gt=0, description="the robot's width, m")

        @model_validator(mode="after")
        def _speed_order(self):
            if self.min_speed > self.max_speed:
                raise ValueError(f"min_speed = {self.min_speed} must not exceed max_speed = {self.max_speed}")
            return self

    def plan(self, grid, pose, goal):
        guide = super().plan(grid, pose, goal)
        if guide is None:
            return None
        p = self.params
        cost, res, origin = self.costs(grid)
        x0, y0, yaw0 = pose
        v, w = (a.ravel() for a in np.meshgrid(np.linspace(p.min_speed, p.max_speed, p.speeds),
                                               np.linspace(-p.max_turn_rate, p.max_turn_rate, p.turn_rates)))
        steps = max(1, int(round(p.horizon / p.dt)))
        yaw = yaw0 + w[:, None] * p.dt * np.arange(steps + 1)[None]  # S x (K + 1), the heading at each step
        x = x0 + np.concatenate([np.zeros((len(v), 1)), np.cumsum(v[:, None] * np.cos(yaw[:, :-1]) * p.dt, 1)], 1)
        y = y0 + np.concatenate([np.zeros((len(v), 1)), np.cumsum(v[:, None] * np.sin(yaw[:, :-1]) * p.dt, 1)], 1)
        # a rollout stops where it first comes within one planning cell of the goal
        near = np.hypot(x - goal[0], y - goal[1]) <= res
        end = np.where(near.any(1), near.argmax(1), steps)
        live = np.arange(steps + 1)[None] <= end[:, None]  # S x (K + 1)
        hit = self._footprint_hits(cost, res, origin, x[:, 1:], y[:, 1:], yaw[:, 1:]) & live[:, 1:]
        ok = ~hit.any(1)
        if not ok.any():
            return guide
        # ground crossed: each step's cell's cost per metre beyond open ground's (so that progress pays) x its length
        step_cost = (_lookup(cost, res, origin, x[:, 1:], y[:, 1:], p.unknown_cost) - 1.0) * (v[:, None] * p.dt)
        ground = np.where(live[:, 1:], step_cost, 0.0).sum(1)
        idx = np.arange(len(v))
        ex, ey = x[idx, end], y[idx, end]
        # the goal term along the guide path: the metres left from its point nearest each rollout's end
        seg = np.hypot(*np.diff(guide, axis=0).T) if len(guide) > 1 else np.zeros(0)
        left = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        if not np.allclose(guide[-1], goal):  # the guide ends at the map's edge: the rest as unknown ground
            left += p.unknown_cost * math.hypot(goal[0] - guide[-1, 0], goal[1] - guide[-1, 1])
        d = np.hypot(ex[:, None] - guide[None, :, 0], ey[:, None] - guide[None, :, 1])  # S x M
        nearest = d.argmin(1)
        score = ground + p.path_weight * d[idx, nearest] + left[nearest]
        best = int(np.argmin(np.where(ok, score, np.inf)))
        path = np.column_stack([x[best, :end[best] + 1], y[best, :end[best] + 1]])
        return np.vstack([path, np.asarray(goal, float)[None]]) if near[best].any() else path

    def _footprint_hits(self, cost, res, origin, x, y, yaw) -> np.ndarray:
        """Whether the footprint at each rollout pose (S x K) covers an obstacle cell of the planning grid."""
        p = self.params
        fx = np.linspace(-p.footprint_length / 2, p.footprint_length / 2, int(math.ceil(p.footprint_length / res)) + 1)
        fy = np.linspace(-p.footprint_width / 2, p.footprint_width / 2, int(math.ceil(p.footprint_width / res)) + 1)
        fx, fy = (a.ravel() for a in np.meshgrid(fx, fy))  # the whole rectangle, points at most a cell apart
        c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
        px, py = x[..., None] + fx * c - fy * s, y[..., None] + fx * s + fy * c
        return np.isinf(_lookup(cost, res, origin, px, py, 1.0)).any(-1)


def _lookup(cost: np.ndarray, res: float, origin: np.ndarray, x: np.ndarray, y: np.ndarray, outside: float) -> np.ndarray:
    """The cost of the cells under world points (any shape); `outside` off the grid."""
    c = np.floor((x - origin[0]) / res).astype(np.int64)
    r = np.floor((y - origin[1]) / res).astype(np.int64)
    inside = (r >= 0) & (c >= 0) & (r < cost.shape[0]) & (c < cost.shape[1])
    return np.where(inside, cost[np.clip(r, 0, cost.shape[0] - 1), np.clip(c, 0, cost.shape[1] - 1)], outside)


@hookimpl
def register_planners(register):
    register(DWA)
