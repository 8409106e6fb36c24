"""The grid map the navigation slots share (docs/navigation.md): numpy only, no torch.

Cell (row, col) covers world x in [origin_x + col * res, + res) and y in [origin_y + row * res, + res):
rows run along y, columns along x, so `imshow(..., origin="lower")` draws it as seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(eq=False)
class GridMap:
    """Traversability (NaN where unknown) and confidence (0 where unknown) on a square grid, at time `t`."""

    origin: np.ndarray  # world xy of the outer corner of cell (0, 0)
    resolution: float  # metres per cell side
    traversability: np.ndarray  # rows x cols float32 in [0, 1], NaN = unknown
    confidence: np.ndarray  # rows x cols float32 in [0, 1], 0 = unknown
    t: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        rows, cols = self.traversability.shape
        return rows, cols

    @property
    def known(self) -> np.ndarray:
        return ~np.isnan(self.traversability)

    def cells(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of world points (N x 2); outside the grid they fall off its index range (`inside`)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        idx = np.floor((xy - self.origin) / self.resolution).astype(np.int64)
        return idx[:, 1], idx[:, 0]

    def inside(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (cols >= 0) & (rows < self.shape[0]) & (cols < self.shape[1])

    def centres(self, rows, cols) -> np.ndarray:
        """World xy (N x 2) of cell centres."""
        return self.origin + (np.stack([np.asarray(cols), np.asarray(rows)], -1) + 0.5) * self.resolution

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1), as matplotlib's `imshow(extent=...)` takes it."""
        x0, y0 = self.origin
        return (x0, x0 + self.shape[1] * self.resolution, y0, y0 + self.shape[0] * self.resolution)
