"""The hard tier: its episodes satisfy its definition, checked apart from the code that picks them
(the boxes of the scene for the straight line, the rooms along the path for the doorway, and the
real renderer's depth for the hidden obstacle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navwm_cli.errors import SimError
from navwm_cli.sim.env import disk_hits_boxes, make_env
from navwm_cli.sim.expert import geodesic_distance, plan_path
from navwm_cli.sim.scene import generate_apartment
from navwm_cli.sim.tasks import make_episodes
from navwm_cli.sim.tiers import footprint_outline, route_facts


def _rooms_along(spec, path: np.ndarray) -> list[str]:
    """The rooms the path's points lie in, in order, without repeats."""
    rooms: list[str] = []
    for a, b in zip(path[:-1], path[1:], strict=True):
        for t in np.linspace(0, 1, 50):
            room = spec.room_at(a + t * (b - a))
            if room is not None and (not rooms or rooms[-1] != room.name):
                rooms.append(room.name)
    return rooms


def _depth_towards(env, xy, point) -> tuple[float, float]:
    """(rendered z-depth straight ahead at camera height, facing ``point`` from ``xy``, the farthest of
    the four centre pixels; the point's distance)."""
    yaw = math.atan2(point[1] - xy[1], point[0] - xy[0])
    depth = env.render_at([xy[0], xy[1], yaw]).depth  # (H, W)
    h, w = depth.shape
    return float(depth[h // 2 - 1: h // 2 + 1, w // 2 - 1: w // 2 + 1].max()), math.dist(xy, point)


@pytest.mark.parametrize(("scene", "task"), [("apartment-5", "point"), ("apartment-41", "image")])
def test_hard_episodes_satisfy_their_definition(scene, task):
    spec = generate_apartment(int(scene.split("-")[1]))
    episodes = make_episodes(spec, task, 3, seed=0, min_geodesic=4.0, max_geodesic=8.0, tier="hard")
    assert episodes == make_episodes(spec, task, 3, seed=0, min_geodesic=4.0, max_geodesic=8.0, tier="hard")
    assert [e.episode_id for e in episodes] == [f"{scene}-{task}-hard-0-{k:04d}" for k in range(3)]
    env = make_env(scene, image_size=128)  # pixel rays within 0.35 deg of the exact bearing
    try:
        for e in episodes:
            start, goal = np.asarray(e.start_pose[:2]), np.asarray(e.goal_pose[:2])
            assert e.tier == "hard" and 4.0 <= geodesic_distance(spec, start, goal) <= 8.0
            rooms = _rooms_along(spec, plan_path(spec, start, goal))
            assert rooms[0] != rooms[-1] and len(rooms) >= 2, rooms  # another room: walls are solid, so a doorway
            segment = [start + t * (goal - start) for t in np.linspace(0, 1, 400)]
            assert any(disk_hits_boxes(spec.obstacle_boxes(), p, 0.01) for p in segment)  # straight line blocked
            facts = route_facts(spec, start, goal)
            assert facts.hidden_on_route
            for name in facts.hidden_on_route:  # the camera sees a nearer surface towards every point of it
                for p in footprint_outline(spec.object_named(name))[::10]:
                    if disk_hits_boxes(spec.obstacle_boxes(), p, 0.0):
                        continue  # a point inside a wall (behind wall-backed furniture): nothing to see there
                    seen, distance = _depth_towards(env, start, p)
                    assert seen < distance - 0.01, (e.episode_id, name, p, seen, distance)
    finally:
        env.close()


def test_visible_objects_are_seen_by_the_camera():
    """The other side of the check above: for an object on an easy route that the floor plan calls
    visible, some outline point is where the depth camera sees it (or something behind it)."""
    spec = generate_apartment(5)
    env = make_env("apartment-5", image_size=32)
    try:
        checked = 0
        for e in make_episodes(spec, "point", 6, seed=0, min_geodesic=1.0, max_geodesic=4.0):
            facts = route_facts(spec, e.start_pose, e.goal_pose)
            for name in set(facts.on_route) - set(facts.hidden_on_route):
                views = [_depth_towards(env, e.start_pose[:2], p) for p in footprint_outline(spec.object_named(name))]
                assert any(seen >= distance - 0.3 for seen, distance in views), (e.episode_id, name)
                checked += 1
        assert checked >= 1
    finally:
        env.close()


def test_easy_episodes_are_unchanged_by_tiers_and_bad_tiers_raise():
    spec = generate_apartment(5)
    easy = make_episodes(spec, "point", 2, seed=0, max_geodesic=4.0)
    assert easy == make_episodes(spec, "point", 2, seed=0, max_geodesic=4.0, tier="easy")
    assert easy[0].episode_id == "apartment-5-point-0-0000" and easy[0].tier == "easy"
    with pytest.raises(SimError, match="unknown tier 'medium'"):
        make_episodes(spec, "point", 1, seed=0, tier="medium")
    with pytest.raises(SimError, match="could only make 0 of 1 hard point episodes"):
        make_episodes(spec, "point", 1, seed=0, min_geodesic=40.0, max_geodesic=41.0, tier="hard")
