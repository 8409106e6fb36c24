"""Carrot following (pure pursuit): steer onto the arc through a point `lookahead` metres along the path."""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from wvn_plugins import Follower, Params, hookimpl


class PurePursuit(Follower):
    """Pure pursuit of a carrot along the path, with speed and turn-rate limits, slowing where traversability is low."""

    name = "pure_pursuit"

    class Params(Params):
        lookahead: float = Field(1.0, gt=0, description="distance of the carrot along the path, m")
        max_speed: float = Field(1.0, gt=0, description="forward speed limit, m/s")
        max_turn_rate: float = Field(1.0, gt=0, description="turn-rate limit, rad/s")
        slow_speed: float = Field(0.3, ge=0, le=1, description="fraction of max_speed over ground of traversability 0")
        turn_in_place: float = Field(60.0, gt=0, le=180, description="carrot farther off the heading than this (deg): turn on the spot")

    def command(self, grid, pose, path):
        p = self.params
        x, y, yaw = pose
        here = np.array([x, y])
        nearest = int(np.argmin(np.hypot(*(path - here).T)))
        ahead = path[nearest:]
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ahead, axis=0).T))]) if len(ahead) > 1 else np.zeros(1)
        far = np.flatnonzero(along >= p.lookahead)
        carrot = ahead[far[0]] if len(far) else ahead[-1]
        dx, dy = carrot - here
        fx, fy = dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw)
        alpha = math.atan2(fy, fx)
        if abs(alpha) > math.radians(p.turn_in_place):
            return 0.0, math.copysign(p.max_turn_rate, alpha)
        speed = p.max_speed * self._slowdown(grid, ahead[: (far[0] + 1) if len(far) else len(ahead)])
        distance = math.hypot(fx, fy)
        speed *= min(1.0, 0.3 + distance / p.lookahead)  # ease in to the end of the path
        curvature = 2.0 * fy / max(distance * distance, 1e-6)
        turn = float(np.clip(speed * curvature, -p.max_turn_rate, p.max_turn_rate))
        if abs(speed * curvature) > p.max_turn_rate:  # keep to the arc: slow down rather than cut the corner
            speed = p.max_turn_rate / abs(curvature)
        return float(speed), turn

    def _slowdown(self, grid, points: np.ndarray) -> float:
        """Speed factor from the lowest known traversability under the path up to the carrot (unknown: no slowing)."""
        rows, cols = grid.cells(points)
        inside = grid.inside(rows, cols)
        values = grid.traversability[rows[inside], cols[inside]]
        values = values[~np.isnan(values)]
        low = float(values.min()) if len(values) else 1.0
        return self.params.slow_speed + (1.0 - self.params.slow_speed) * low


@hookimpl
def register_followers(register):
    register(PurePursuit)
