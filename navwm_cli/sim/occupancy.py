"""A 2D occupancy grid of an apartment's walls and furniture footprints."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from navwm_cli.errors import SimError
from navwm_cli.sim.scene import ApartmentSpec


@dataclass(frozen=True)
class OccupancyGrid:
    """``occupied[i, j]`` covers the cell whose centre is ``origin + (j, i) * resolution``.

    Rows index y, columns index x; True means occupied (or outside the apartment).
    """

    occupied: np.ndarray  # (H, W) bool
    resolution: float  # metres per cell
    origin: tuple[float, float]  # world xy of the centre of cell (0, 0)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in cells."""
        return self.occupied.shape  # type: ignore[return-value]

    @classmethod
    def from_spec(cls, spec: ApartmentSpec, resolution: float = 0.05) -> OccupancyGrid:
        """Rasterise walls and furniture; a cell is occupied if its centre is inside a box."""
        if resolution <= 0:
            raise SimError(f"grid resolution must be > 0 metres, got {resolution}")
        x0, y0, x1, y1 = spec.bounds
        width = int(np.ceil((x1 - x0) / resolution))
        height = int(np.ceil((y1 - y0) / resolution))
        origin = (x0 + resolution / 2, y0 + resolution / 2)
        xs = origin[0] + resolution * np.arange(width)
        ys = origin[1] + resolution * np.arange(height)
        occupied = np.zeros((height, width), dtype=bool)
        for cx, cy, hx, hy in spec.obstacle_boxes():
            cols = (xs >= cx - hx) & (xs <= cx + hx)
            rows = (ys >= cy - hy) & (ys <= cy + hy)
            occupied[np.ix_(rows, cols)] = True
        # The outermost ring is always blocked so nothing plans along the boundary.
        occupied[[0, -1], :] = True
        occupied[:, [0, -1]] = True
        return cls(occupied, float(resolution), origin)

    def inflate(self, radius: float) -> OccupancyGrid:
        """A grid where every cell within ``radius`` metres of an occupied cell is occupied."""
        if radius < 0:
            raise SimError(f"inflation radius must be >= 0 metres, got {radius}")
        r = int(np.ceil(radius / self.resolution))
        out = self.occupied.copy()
        height, width = out.shape
        padded = np.pad(self.occupied, r, constant_values=True)
        for di in range(-r, r + 1):
            for dj in range(-r, r + 1):
                if (di * di + dj * dj) * self.resolution**2 > radius**2 + 1e-12:
                    continue
                out |= padded[r + di : r + di + height, r + dj : r + dj + width]
        return OccupancyGrid(out, self.resolution, self.origin)

    def world_to_cell(self, xy: Any) -> tuple[int, int]:
        """(row, col) of the cell containing world point ``xy`` (may lie outside the grid)."""
        col = int(np.floor((xy[0] - self.origin[0]) / self.resolution + 0.5))
        row = int(np.floor((xy[1] - self.origin[1]) / self.resolution + 0.5))
        return row, col

    def cell_to_world(self, cell: Any) -> np.ndarray:
        """World xy of the centre of cell (row, col)."""
        row, col = cell
        return np.array([self.origin[0] + col * self.resolution,
                         self.origin[1] + row * self.resolution])

    def in_bounds(self, cell: Any) -> bool:
        """True if (row, col) lies inside the grid."""
        return 0 <= cell[0] < self.occupied.shape[0] and 0 <= cell[1] < self.occupied.shape[1]

    def is_free(self, xy: Any) -> bool:
        """True if the cell containing ``xy`` is inside the grid and unoccupied."""
        cell = self.world_to_cell(xy)
        return self.in_bounds(cell) and not bool(self.occupied[cell])

    def sample_free(self, rng: np.random.Generator, clearance: float = 0.0) -> np.ndarray:
        """A uniformly random free point at least ``clearance`` metres from any obstacle."""
        grid = self.inflate(clearance) if clearance > 0 else self
        rows, cols = np.nonzero(~grid.occupied)
        if rows.size == 0:
            raise SimError(f"no free cell with clearance {clearance} m in this grid")
        k = int(rng.integers(rows.size))
        jitter = rng.uniform(-0.5, 0.5, 2) * self.resolution * 0.5
        return self.cell_to_world((rows[k], cols[k])) + jitter

    def components(self) -> np.ndarray:
        """Label 4-connected free regions: (H, W) int array, 0 on occupied cells."""
        labels = np.zeros(self.occupied.shape, dtype=np.int32)
        free = ~self.occupied
        next_label = 0
        while True:
            remaining = np.argwhere(free & (labels == 0))
            if remaining.size == 0:
                return labels
            next_label += 1
            region = np.zeros_like(free)
            region[tuple(remaining[0])] = True
            while True:  # grow by one cell in each direction until it stops changing
                grown = region.copy()
                grown[1:] |= region[:-1]
                grown[:-1] |= region[1:]
                grown[:, 1:] |= region[:, :-1]
                grown[:, :-1] |= region[:, 1:]
                grown &= free
                if np.array_equal(grown, region):
                    break
                region = grown
            labels[region] = next_label
