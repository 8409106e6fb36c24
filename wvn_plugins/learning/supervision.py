"""The supervision graph: the robot's recent footprint track and its scores (SPEC section 3).

Scored states come in (`ScoredState`: time, base pose, tau); footprints go out: the
ground quadrilateral between two consecutive track nodes, with a score, ready to be
reprojected into the mission graph's images (`wvn_plugins.learning.mission`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from ..config import SupervisionConfig
from ..core.errors import InputError
from ..core.geometry import Pose
from ..core.types import ScoredState


@dataclass(frozen=True, eq=False)
class Footprint:
    """The ground patch the robot covered between two consecutive track nodes."""

    t: float  # time of the newer node
    polygon: np.ndarray  # 4 x 3 world points: left, right of the older node; right, left of the newer
    tau: float  # footprint_tau 'lower': the lower score of its two nodes (a patch is as good as its worst end); 'newer'

    @property
    def centre(self) -> np.ndarray:
        return self.polygon.mean(axis=0)


class SupervisionGraph:
    """Footprint track of (time, base pose, tau) nodes at least `d_sup` apart.

    ``mode: distance`` (release) keeps the nodes within `max_distance` of the newest,
    measured along the track (``window: track``; for a straight walk, the release's
    window; on a loop it still bounds the track) or, as the release, in a straight line
    from the newest node, dropping the oldest while they lie farther (``window: straight``).
    ``mode: ring`` (paper) keeps the last `n_sup`. A footprint's tau is the lower of its
    two nodes' (``footprint_tau: lower``) or the newer node's (``newer``, release).
    A state closer than `d_sup` to the newest node adds no node: the newest node keeps
    the lower tau, so a robot that gets stuck marks the spot it is stuck on, and the next
    footprint carries it.

    The footprint is drawn at ground level: `base_height` metres below the base frame,
    along the base's own z axis (0 when the base pose is already on the ground, as the
    simulator writes it). Its side points lie `footprint_width` / 2 to either side along
    the base's lateral (y) axis.
    """

    def __init__(self, config: SupervisionConfig, footprint_width: float, base_height: float = 0.0):
        if not (math.isfinite(footprint_width) and footprint_width > 0):
            raise InputError(f"robot.footprint_width = {footprint_width}: expected a width > 0 in metres (ANYmal: 0.3)")
        if not math.isfinite(base_height):
            raise InputError(f"robot.base_height = {base_height}: expected a finite height in metres (default 0.0)")
        self.config = config
        self.footprint_width = float(footprint_width)
        self.base_height = float(base_height)
        self._nodes: deque[ScoredState] = deque()
        self._footprints: deque[Footprint] = deque()  # _footprints[i] joins _nodes[i] and _nodes[i + 1]
        self._track_length: deque[float] = deque()  # length of each footprint along the track

    @property
    def nodes(self) -> list[ScoredState]:
        return list(self._nodes)

    @property
    def footprints(self) -> list[Footprint]:
        """The footprints of the kept track, oldest first (to paint into a new mission node)."""
        return list(self._footprints)

    def add(self, scored: ScoredState) -> list[Footprint]:
        """Take one scored state; return the footprint it completes (none or one)."""
        tau = float(scored.tau)
        if not (0.0 <= tau <= 1.0):
            raise InputError(f"supervision graph: score tau = {tau} at t = {scored.t} s is outside [0, 1]")
        if self._nodes and scored.t < self._nodes[-1].t:
            raise InputError(
                f"supervision graph: scored state at t = {scored.t} s comes after one at "
                f"t = {self._nodes[-1].t} s; scores must arrive in time order"
            )
        if not self._nodes:
            self._nodes.append(scored)
            return []
        newest = self._nodes[-1]
        step = float(np.linalg.norm(scored.T_world_base.translation - newest.T_world_base.translation))
        if step < self.config.d_sup:
            if tau < newest.tau:
                self._nodes[-1] = replace(newest, tau=tau)
            return []
        footprint_tau = tau if self.config.footprint_tau == "newer" else min(newest.tau, tau)
        footprint = Footprint(scored.t, np.vstack([self._sides(newest), self._sides(scored)[::-1]]), footprint_tau)
        self._nodes.append(scored)
        self._footprints.append(footprint)
        self._track_length.append(step)
        self._trim()
        return [footprint]

    def _sides(self, node: ScoredState) -> np.ndarray:
        """Left and right side points of a node at ground level (2 x 3, world)."""
        half = self.footprint_width / 2
        return node.T_world_base.apply(np.array([[0.0, half, -self.base_height], [0.0, -half, -self.base_height]]))

    def _too_long(self) -> bool:
        config = self.config
        if config.mode == "ring":
            return len(self._nodes) > config.n_sup
        if config.window == "straight":
            oldest, newest = self._nodes[0].T_world_base.translation, self._nodes[-1].T_world_base.translation
            return float(np.linalg.norm(oldest - newest)) > config.max_distance
        return sum(self._track_length) > config.max_distance

    def _trim(self) -> None:
        while self._footprints and self._too_long():
            self._nodes.popleft()
            self._footprints.popleft()
            self._track_length.popleft()

    def state_dict(self) -> dict:
        """The kept track as plain numbers (loadable with torch.load(weights_only=True))."""
        return {"nodes": [[n.t, n.tau, *n.T_world_base.matrix.ravel().tolist()] for n in self._nodes]}

    @classmethod
    def from_state_dict(cls, state: dict, config: SupervisionConfig, footprint_width: float, base_height: float = 0.0):
        graph = cls(config, footprint_width, base_height)
        for t, tau, *matrix in state["nodes"]:
            graph.add(ScoredState(t, Pose(np.array(matrix, dtype=np.float64).reshape(4, 4)), tau))
        return graph
