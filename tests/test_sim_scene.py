"""Procedural apartments: names, determinism, rooms, doors, furniture, connectivity."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from navwm_cli.errors import SimError
from navwm_cli.sim.expert import planning_grid
from navwm_cli.sim.mjcf import to_mjcf
from navwm_cli.sim.scene import PALETTE, generate_apartment, parse_scene_name

SEEDS = range(10)


def test_parse_scene_name() -> None:
    assert parse_scene_name("apartment-7") == 7
    assert parse_scene_name("apartment-123") == 123
    for bad in ("apartment", "apartment-x", "house-3", "apartment--1", ""):
        with pytest.raises(SimError, match="scene name"):
            parse_scene_name(bad)


def test_same_seed_same_apartment_and_mjcf() -> None:
    a, b = generate_apartment(5), generate_apartment(5)
    assert a.to_dict() == b.to_dict()
    assert to_mjcf(a) == to_mjcf(b)
    assert a.name == "apartment-5" and a.seed == 5


def test_different_seeds_differ() -> None:
    dicts = [generate_apartment(s).to_dict() for s in range(5)]
    for x, y in itertools.combinations(dicts, 2):
        assert x["objects"] != y["objects"]
        assert x["bounds"] != y["bounds"]


@pytest.mark.parametrize("seed", SEEDS)
def test_rooms_doors_and_furniture(seed: int) -> None:
    spec = generate_apartment(seed)
    names = [r.name for r in spec.rooms]
    assert len(names) >= 3 and len(set(names)) == len(names)
    assert len(spec.doors) >= len(spec.rooms) - 1
    assert all(d.width >= 0.9 for d in spec.doors)
    assert len(spec.objects) >= 8
    assert len({o.cls for o in spec.objects}) >= 5
    assert len({o.name for o in spec.objects}) == len(spec.objects)
    assert len({(o.cls, o.colour) for o in spec.objects}) == len(spec.objects)
    heights = {round(o.half_size[2], 2) for o in spec.objects}
    assert len(heights) >= 4
    for obj in spec.objects:
        assert obj.name == f"{obj.colour} {obj.cls}"
        assert obj.colour in PALETTE and obj.rgb == PALETTE[obj.colour]
        room = next(r for r in spec.rooms if r.name == obj.room)
        hx, hy = obj.half_xy
        x0, y0, x1, y1 = room.rect
        assert x0 <= obj.center[0] - hx and obj.center[0] + hx <= x1
        assert y0 <= obj.center[1] - hy and obj.center[1] + hy <= y1
    # Furniture footprints never overlap one another.
    for a, b in itertools.combinations(spec.objects, 2):
        gap_x = abs(a.center[0] - b.center[0]) - a.half_xy[0] - b.half_xy[0]
        gap_y = abs(a.center[1] - b.center[1]) - a.half_xy[1] - b.half_xy[1]
        assert max(gap_x, gap_y) > 0, (a.name, b.name)
    # Each room has its own floor style/colour and wall colour.
    assert len({(r.floor_style, r.floor_rgb) for r in spec.rooms}) == len(spec.rooms)
    assert len({r.wall_rgb for r in spec.rooms}) == len(spec.rooms)


@pytest.mark.parametrize("seed", range(6))
def test_free_space_is_connected_for_the_robot(seed: int) -> None:
    grid = planning_grid(generate_apartment(seed))
    labels = grid.components()
    assert labels.max() == 1
    # Every room has room for the robot.
    spec = generate_apartment(seed)
    for room in spec.rooms:
        x0, y0, x1, y1 = room.rect
        (r0, c0), (r1, c1) = grid.world_to_cell((x0, y0)), grid.world_to_cell((x1, y1))
        assert np.any(labels[r0:r1, c0:c1] == 1), room.name


def test_mjcf_has_textured_floors_lights_and_no_shadows() -> None:
    xml = to_mjcf(generate_apartment(2), image_size=128)
    assert 'shadowsize="0"' in xml and 'offsamples="0"' in xml
    assert 'castshadow="true"' not in xml
    assert xml.count('builtin="checker"') + xml.count('builtin="flat"') >= 3
    assert 'offwidth="128"' in xml


def test_negative_seed_rejected() -> None:
    with pytest.raises(SimError, match="seed"):
        generate_apartment(-1)


def test_every_seed_to_200_generates_with_doors_that_fit_their_walls() -> None:
    """apartment-18 once crashed: a 1.5-1.7 m shared wall had no room for a 1.1 m door and its margins."""
    for seed in range(200):
        spec = generate_apartment(seed)
        assert all(0.9 <= d.width <= 1.1 for d in spec.doors), seed
