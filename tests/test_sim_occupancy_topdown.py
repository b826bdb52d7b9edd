"""Occupancy grid geometry and top-down pictures."""

from __future__ import annotations

import numpy as np
import pytest

from navwm_cli.errors import SimError
from navwm_cli.sim.occupancy import OccupancyGrid
from navwm_cli.sim.scene import generate_apartment
from navwm_cli.sim.topdown import render_topdown


def test_grid_marks_walls_and_furniture() -> None:
    spec = generate_apartment(1)
    grid = OccupancyGrid.from_spec(spec, resolution=0.05)
    x0, y0, x1, y1 = spec.bounds
    assert grid.shape == (int(np.ceil((y1 - y0) / 0.05)), int(np.ceil((x1 - x0) / 0.05)))
    for obj in spec.objects:
        assert not grid.is_free(obj.center)
    for wall in spec.walls:
        assert not grid.is_free(wall.center)
    assert not grid.is_free((-1.0, -1.0))
    assert 0.4 < (~grid.occupied).mean() < 0.95


def test_cell_world_round_trip() -> None:
    grid = OccupancyGrid.from_spec(generate_apartment(2), resolution=0.1)
    for cell in [(0, 0), (5, 7), (grid.shape[0] - 1, grid.shape[1] - 1)]:
        assert grid.world_to_cell(grid.cell_to_world(cell)) == cell
    assert grid.world_to_cell(np.array(grid.origin) + 0.049) == (0, 0)


def test_inflate_grows_obstacles_by_the_radius() -> None:
    grid = OccupancyGrid.from_spec(generate_apartment(3))
    inflated = grid.inflate(0.3)
    assert np.all(inflated.occupied[grid.occupied])
    assert inflated.occupied.sum() > grid.occupied.sum()
    # A free cell 0.2 m from an obstacle is blocked at radius 0.3 and free at radius 0.1.
    rows, cols = np.nonzero(~grid.occupied & grid.inflate(0.2).occupied & ~grid.inflate(0.15).occupied)
    xy = grid.cell_to_world((rows[0], cols[0]))
    assert grid.is_free(xy) and not inflated.is_free(xy) and grid.inflate(0.1).is_free(xy)
    with pytest.raises(SimError, match="radius"):
        grid.inflate(-1.0)


def test_sample_free_respects_clearance() -> None:
    grid = OccupancyGrid.from_spec(generate_apartment(4))
    clear = grid.inflate(0.4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        xy = grid.sample_free(rng, clearance=0.4)
        assert clear.is_free(xy)


def test_topdown_picture() -> None:
    spec = generate_apartment(7)
    trajectory = np.array([[1.0, 1.0], [2.0, 1.5], [3.0, 1.0]])
    plain = render_topdown(spec, px_per_m=30, labels=False)
    x0, y0, x1, y1 = spec.bounds
    assert plain.dtype == np.uint8 and plain.ndim == 3 and plain.shape[2] == 3
    assert plain.shape[0] == pytest.approx((y1 - y0 + 0.6) * 30, abs=1)
    assert plain.shape[1] == pytest.approx((x1 - x0 + 0.6) * 30, abs=1)
    assert len(np.unique(plain.reshape(-1, 3), axis=0)) >= len(spec.objects)
    drawn = render_topdown(spec, trajectories=[trajectory], poses=[(2.0, 2.0, 0.5)],
                           goals=[(3.0, 3.0)], px_per_m=30, colours=[(255, 0, 255)])
    assert np.any(np.all(drawn == (255, 0, 255), axis=-1))  # the trajectory colour
    assert np.any(np.all(drawn == (220, 0, 0), axis=-1))  # the goal cross
    assert not np.array_equal(render_topdown(spec, px_per_m=30), plain)  # labels drawn
