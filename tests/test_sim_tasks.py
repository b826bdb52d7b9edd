"""Episodes: reproducibility, goal frames, start-frame goal points, JSONL round trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from navwm_cli.errors import DataError, SimError
from navwm_cli.sim.env import make_env
from navwm_cli.sim.expert import planning_grid
from navwm_cli.sim.scene import generate_apartment
from navwm_cli.sim.tasks import (
    distance_to_object,
    goal_distance,
    load_episodes,
    make_episodes,
    render_goal_images,
    save_episodes,
    to_start_frame,
)


@pytest.mark.parametrize("task", ["image", "point", "language"])
def test_episodes_are_reproducible_and_valid(task: str) -> None:
    spec = generate_apartment(4)
    a = make_episodes(spec, task, 6, seed=1, min_geodesic=1.5, max_geodesic=12.0)
    assert a == make_episodes(spec, task, 6, seed=1, min_geodesic=1.5, max_geodesic=12.0)
    assert a != make_episodes(spec, task, 6, seed=2, min_geodesic=1.5, max_geodesic=12.0)
    assert len({e.episode_id for e in a}) == 6
    grid = planning_grid(spec)
    for e in a:
        assert e.scene == "apartment-4" and e.task == task
        assert 1.5 <= e.geodesic_distance <= 12.0
        assert e.geodesic_distance >= math.dist(e.start_pose[:2], e.goal_pose[:2]) - 1e-9
        assert grid.is_free(e.start_pose[:2]) and grid.is_free(e.goal_pose[:2])
        if task == "language":
            obj = spec.object_named(e.target)
            assert e.success_radius == 1.0
            assert obj.name in e.instruction
            assert goal_distance(e, e.goal_pose, spec) <= 0.75
            assert goal_distance(e, e.start_pose, spec) > e.success_radius + 0.5  # never a success at the start
            assert spec.room_at(e.goal_pose).name == obj.room
            # The goal pose faces the target.
            to_obj = math.atan2(obj.center[1] - e.goal_pose[1], obj.center[0] - e.goal_pose[0])
            assert abs(math.remainder(to_obj - e.goal_pose[2], 2 * math.pi)) < 1e-6
        else:
            assert e.target is None and e.instruction == "" and e.success_radius == 0.5


def test_language_instructions_vary() -> None:
    episodes = make_episodes(generate_apartment(2), "language", 12, seed=0)
    assert len({e.instruction.split(" the ")[0] for e in episodes}) >= 3


def test_goal_point_is_in_the_start_frame() -> None:
    assert np.allclose(to_start_frame((1.0, 1.0, math.pi / 2), (1.0, 3.0)), (2.0, 0.0))
    assert np.allclose(to_start_frame((1.0, 1.0, math.pi / 2), (0.0, 1.0)), (0.0, 1.0))
    assert np.allclose(to_start_frame((0.0, 0.0, math.pi), (-1.0, 0.0)), (1.0, 0.0))
    for e in make_episodes(generate_apartment(1), "point", 5, seed=3):
        x, y, yaw = e.start_pose
        gx, gy = e.goal_point
        world = (x + gx * math.cos(yaw) - gy * math.sin(yaw), y + gx * math.sin(yaw) + gy * math.cos(yaw))
        assert np.allclose(world, e.goal_pose[:2])
        assert math.hypot(gx, gy) == pytest.approx(math.dist(e.start_pose[:2], e.goal_pose[:2]))


def test_jsonl_round_trip_and_bad_files(tmp_path: Path) -> None:
    spec = generate_apartment(3)
    episodes = make_episodes(spec, "language", 3, seed=0) + make_episodes(spec, "point", 2, seed=0)
    path = save_episodes(tmp_path / "eps" / "episodes.jsonl", episodes)
    assert len(path.read_text().splitlines()) == 5
    assert load_episodes(path) == episodes
    bad = tmp_path / "bad.jsonl"
    bad.write_text(path.read_text().splitlines()[0] + "\n{not json\n")
    with pytest.raises(DataError, match="bad.jsonl:2"):
        load_episodes(bad)
    bad.write_text('{"episode_id": "x"}\n')
    with pytest.raises(DataError, match="expected episode fields"):
        load_episodes(bad)
    with pytest.raises(DataError, match="does not exist"):
        load_episodes(tmp_path / "missing.jsonl")


def test_bad_requests_raise() -> None:
    spec = generate_apartment(0)
    with pytest.raises(SimError, match="unknown task"):
        make_episodes(spec, "object", 1, seed=0)
    with pytest.raises(SimError, match="could only make"):
        make_episodes(spec, "point", 2, seed=0, min_geodesic=100.0)


def test_render_goal_images(tmp_path: Path) -> None:
    episodes = make_episodes(generate_apartment(5), "image", 2, seed=0)
    with make_env("apartment-5") as env:
        paths = render_goal_images(env, episodes, tmp_path)
        assert [p.name for p in paths] == [f"{e.episode_id}.png" for e in episodes]
        for p, e in zip(paths, episodes, strict=True):
            assert np.array_equal(np.asarray(Image.open(p)), env.render_at(e.goal_pose).rgb)
        other = make_episodes(generate_apartment(6), "image", 1, seed=0)
        with pytest.raises(SimError, match="apartment-6"):
            render_goal_images(env, other, tmp_path)


def test_distance_to_object_is_zero_inside_and_grows_outside() -> None:
    obj = generate_apartment(0).objects[0]
    hx, _ = obj.half_xy
    assert distance_to_object(obj, obj.center) == 0.0
    assert distance_to_object(obj, (obj.center[0] + hx + 0.4, obj.center[1])) == pytest.approx(0.4)
