"""A* on the grid map: a cost per metre from traversability, confidence and unknown cells, the footprint inflated.

The map is pooled to the planning resolution (each planning cell takes its lowest
traversability and its mean confidence, so a thin obstacle is not lost). A known cell
costs 1 + trav_weight (1 - traversability)^2 per metre, blended towards unknown_cost by
its lack of confidence; an unknown cell costs unknown_cost. Cells below `lethal` are
obstacles: impassable, and the cells within `inflation` of them cost inflated_cost, so
that paths keep the footprint's turning circle clear and a robot that starts inside still leaves.
A goal off the map is reached through the map's edge, the rest costed as unknown ground
in a straight line. The heuristic (straight-line distance x the cheapest cost, 1) is
admissible, so the path is the cheapest on the pooled grid; the search stops after
`max_expansions` cells or when nothing is left: no path (None).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from pydantic import Field
from scipy.ndimage import distance_transform_edt

from wvn_plugins import GridMap, Params, Planner, hookimpl

STEPS = [(dr, dc, math.hypot(dr, dc)) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


class AStar(Planner):
    """A* over a cost from traversability, confidence and unknown cells, the robot's footprint inflated; bounded search."""

    name = "astar"

    class Params(Params):
        resolution: float = Field(0.2, gt=0, le=5, description="planning cell side, m (the map is pooled to it)")
        trav_weight: float = Field(10.0, ge=0, description="extra cost per metre of a cell of traversability 0")
        unknown_cost: float = Field(1.5, ge=1, description="cost per metre of unknown ground (known open ground: 1)")
        lethal: float = Field(0.05, ge=0, le=1, description="cells below this traversability are obstacles")
        inflation: float = Field(0.5, ge=0, description="obstacles grow by this much (the footprint's circumscribed radius + margin), m")
        inflated_cost: float = Field(50.0, ge=1, description="cost per metre inside an obstacle's inflation")
        max_expansions: int = Field(200_000, ge=1, description="cells expanded before the search gives up (no path)")

    def costs(self, grid: GridMap) -> tuple[np.ndarray, float, np.ndarray]:
        """Cost per metre of each planning cell (inf: obstacle), the planning resolution, and its origin."""
        p = self.params
        k = max(1, int(round(p.resolution / grid.resolution)))
        rows, cols = grid.shape[0] // k, grid.shape[1] // k
        trav = grid.traversability[:rows * k, :cols * k].reshape(rows, k, cols, k)
        conf = grid.confidence[:rows * k, :cols * k].reshape(rows, k, cols, k).mean((1, 3))
        with np.errstate(all="ignore"):  # all-unknown blocks: NaN
            low = np.nanmin(np.where(np.isnan(trav), np.inf, trav), axis=(1, 3))
        known = np.isfinite(low)
        own = 1.0 + p.trav_weight * (1.0 - np.where(known, low, 1.0)) ** 2
        cost = np.where(known, conf * own + (1 - conf) * p.unknown_cost, p.unknown_cost)
        obstacle = known & (low < p.lethal)
        if obstacle.any():
            near = distance_transform_edt(~obstacle) * grid.resolution * k <= p.inflation + 1e-9
            cost = np.where(near, np.maximum(cost, p.inflated_cost), cost)
        cost[obstacle] = np.inf
        return cost, grid.resolution * k, grid.origin

    def plan(self, grid, pose, goal):
        cost, res, origin = self.costs(grid)
        rows, cols = cost.shape
        start = _cell(pose[:2], origin, res)
        if not (0 <= start[0] < rows and 0 <= start[1] < cols):
            return None  # the robot is off its own map: nothing to plan on
        target = _cell(goal, origin, res)
        on_map = 0 <= target[0] < rows and 0 <= target[1] < cols
        unknown = self.params.unknown_cost
        # the heuristic of every cell at once: straight-line metres to the goal (x the cheapest cost, 1)
        ys, xs = origin[1] + (np.arange(rows) + 0.5) * res, origin[0] + (np.arange(cols) + 0.5) * res
        h = np.hypot(goal[0] - xs[None, :], goal[1] - ys[:, None]).ravel().tolist()
        flat_cost = cost.ravel().tolist()
        start_id = start[0] * cols + start[1]
        flat_cost[start_id] = min(flat_cost[start_id], self.params.inflated_cost)  # the robot's own cell: leave it
        target_id = target[0] * cols + target[1] if on_map else -2
        g = [math.inf] * (rows * cols + 1)  # the last entry: the way off the map towards an off-map goal
        EXIT = rows * cols
        g[start_id] = 0.0
        parent: dict[int, int] = {}
        heap = [(h[start_id], 0.0, start_id)]
        closed = bytearray(rows * cols)
        steps = [(dr * cols + dc, dr, dc, length * res) for dr, dc, length in STEPS]
        expansions = 0
        while heap and expansions < self.params.max_expansions:
            _, gc, node = heapq.heappop(heap)
            if node == EXIT:
                break
            if closed[node]:
                continue
            closed[node] = 1
            expansions += 1
            if node == target_id:
                return self._path(parent, node, cols, origin, res, goal)
            r, c = divmod(node, cols)
            border = r == 0 or c == 0 or r == rows - 1 or c == cols - 1
            if border and not on_map:
                total = gc + unknown * h[node]
                if total < g[EXIT]:
                    g[EXIT], parent[EXIT] = total, node
                    heapq.heappush(heap, (total, total, EXIT))
            here = flat_cost[node]
            for offset, dr, dc, length in steps:
                if border and not (0 <= r + dr < rows and 0 <= c + dc < cols):
                    continue
                nb = node + offset
                step = flat_cost[nb]
                if step == math.inf or closed[nb]:
                    continue
                ng = gc + 0.5 * (here + step) * length
                if ng < g[nb]:
                    g[nb], parent[nb] = ng, node
                    heapq.heappush(heap, (ng + h[nb], ng, nb))
        else:
            return None  # nothing left to expand, or the bound reached: no path
        return self._path(parent, parent[EXIT], cols, origin, res, goal, exit_only=True)

    @staticmethod
    def _path(parent, node, cols, origin, res, goal, exit_only=False) -> np.ndarray:
        cells = [node]
        while cells[-1] in parent:
            cells.append(parent[cells[-1]])
        rc = np.array([divmod(n, cols) for n in reversed(cells)], float)
        path = origin + (rc[:, ::-1] + 0.5) * res
        if exit_only:
            return path  # ends at the map's edge, towards the goal
        return np.vstack([path[:-1], np.asarray(goal, float)[None]]) if len(path) > 1 else np.asarray(goal, float)[None]


def _cell(xy, origin, res) -> tuple[int, int]:
    c, r = np.floor((np.asarray(xy, float) - origin) / res).astype(int)
    return int(r), int(c)


@hookimpl
def register_planners(register):
    register(AStar)
