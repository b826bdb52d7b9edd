"""Topological memory on a synthetic traversal: build, localise near the last node, subgoal, arrival."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from navwm_cli.planning import PlanningError
from navwm_cli.planning.topomap import TopologicalMap, TopoNavigator, pixel_distance, scorer_distance
from navwm_cli.scoring.base import GoalScorer, Imagination


def traversal(T: int = 21) -> np.ndarray:
    """(T, 8, 8, 3) frames whose brightness grows 10 levels per frame: frame t is 'place t'."""
    return np.stack([np.full((8, 8, 3), 10 * t, np.uint8) for t in range(T)])


def test_nodes_every_k_frames_keep_the_goal_end():
    graph = TopologicalMap.from_frames(traversal(21), every=4)
    assert [n.frame for n in graph.nodes] == [0, 4, 8, 12, 16, 20]
    graph = TopologicalMap.from_frames(traversal(19), every=4)
    assert [n.frame for n in graph.nodes][-2:] == [16, 18]
    assert graph.shortest_path(0, 4) == [0, 1, 2, 3, 4]
    with pytest.raises(PlanningError, match="every"):
        TopologicalMap.from_frames(traversal(5), every=0)


def test_localise_subgoal_and_arrival():
    frames = traversal(21)
    nav = TopoNavigator(TopologicalMap.from_frames(frames, every=4), pixel_distance, window=1)
    assert nav.subgoal(frames[5]).frame == 8  # localised at node 1 (frame 4), next node toward the goal
    assert nav.current == 1 and not nav.arrived()
    # Only nodes within one hop of the last fix are searched: a frame looking like the goal is
    # matched to node 2, not teleported to node 5.
    assert nav.localise(frames[20]) == 2
    for t in (12, 16, 19):
        nav.localise(frames[t])
    assert nav.current == 5 and nav.arrived()
    assert nav.subgoal(frames[20]).index == 5  # at the goal, the subgoal is the goal
    strict = TopoNavigator(TopologicalMap.from_frames(frames, every=4), pixel_distance, arrival_distance=1e-6)
    strict.localise(frames[19])
    assert strict.current == 5 and not strict.arrived() and strict.arrived(frames[20])


def test_first_fix_searches_every_node_and_shortcuts_shorten_the_route():
    frames = traversal(21)
    graph = TopologicalMap.from_frames(frames, every=4)
    nav = TopoNavigator(graph, pixel_distance, window=1)
    assert nav.localise(frames[13]) == 3
    graph.add_edge(0, 4)
    nav.current = 0
    assert nav.route() == [0, 4, 5]


class Mean(GoalScorer):
    """Image goal: difference of mean brightness of the last frame (a stand-in for lpips)."""

    scorer_id, goal_kind = "test-mean", "image"

    def encode_goal(self, goal):
        return float(np.mean(goal))

    def score(self, imagination: Imagination, goal_state):
        return np.abs(imagination.rgb[:, -1].reshape(len(imagination), -1).mean(axis=1) - goal_state)


def test_scorer_distance_is_the_image_scorers_cost():
    frames = traversal(9)
    d = scorer_distance(Mean())(frames[3], frames)
    np.testing.assert_allclose(d, np.abs(np.arange(9) - 3) * 10.0)
    with pytest.raises(PlanningError, match="image scorer"):
        class Point(Mean):
            scorer_id, goal_kind = "test-point", "point"
        scorer_distance(Point())


def test_built_from_a_gnm_trajectory_and_a_folder(tmp_path):
    from navwm_cli.data import format as fmt

    frames = traversal(10)
    poses = np.stack([np.arange(10) * 0.1, np.zeros(10), np.zeros(10)], axis=1)
    fmt.write_trajectory(tmp_path / "ds", "traj_0", frames, poses)
    graph = TopologicalMap.from_trajectory(tmp_path / "ds" / "traj_0", every=3)
    assert [n.frame for n in graph.nodes] == [0, 3, 6, 9]
    np.testing.assert_allclose(graph.nodes[2].pose, [0.6, 0.0, 0.0])
    folder = tmp_path / "frames"
    folder.mkdir()
    for t in range(11):  # natural order: 10.png comes after 9.png
        Image.fromarray(np.full((8, 8, 3), 20 * t, np.uint8)).save(folder / f"{t}.png")
    graph = TopologicalMap.from_folder(folder, every=5)
    assert [int(n.image.mean()) for n in graph.nodes] == [0, 100, 200]
    with pytest.raises(PlanningError, match="no"):
        TopologicalMap.from_folder(tmp_path / "ds")
