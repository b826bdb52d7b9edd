"""navwm data with visualnav-transformer and NWM, without their repositories.

Their label computations are written here from their definitions (visualnav-transformer's
``vint_dataset.py`` ``_compute_actions`` and ``__getitem__``, NWM's ``datasets.py`` and ``misc.py``):
positions in the robot frame as ``(p - p_t) @ R(yaw_t)``, divided by ``metric_waypoint_spacing``
(times the waypoint spacing for ViNT), read from their ``data_config.yaml``, with the pickles
read by plain ``pickle.load`` as theirs do. navwm's windows and samples must give the same labels.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import yaml

from navwm_cli.config import load_config
from navwm_cli.data import format as fmt
from navwm_cli.data.windows import WindowDataset
from navwm_cli.training.policy import GoalSampler

from .conftest import make_poses
from .helpers import TINY, navwm, train_tiny

SPACING = 0.2  # metric_waypoint_spacing of the dataset (its poses move 0.125 m a frame: the value must be read)


# --------------------------------------------------------------------------- their definitions


def their_traj_data(root: Path, name: str) -> dict[str, np.ndarray]:
    with open(root / name / "traj_data.pkl", "rb") as f:  # their loaders' plain pickle.load
        return pickle.load(f)


def to_local_coords(positions: np.ndarray, curr_pos: np.ndarray, curr_yaw: float) -> np.ndarray:
    rotmat = np.array([[np.cos(curr_yaw), -np.sin(curr_yaw)], [np.sin(curr_yaw), np.cos(curr_yaw)]])
    return (positions - curr_pos).dot(rotmat)


def vint_actions(traj: dict[str, np.ndarray], curr: int, len_traj_pred: int, waypoint_spacing: int,
                 metric_waypoint_spacing: float) -> np.ndarray:
    """ViNT's ``_compute_actions`` with learn_angle and normalize, then ``calculate_sin_cos``: (L, 4)."""
    end = curr + len_traj_pred * waypoint_spacing + 1
    yaw = traj["yaw"][curr:end:waypoint_spacing]
    positions = traj["position"][curr:end:waypoint_spacing]
    waypoints = to_local_coords(positions, positions[0], yaw[0])
    actions = np.concatenate([waypoints[1:], (yaw[1:] - yaw[0])[:, None]], axis=-1)
    actions[:, :2] /= metric_waypoint_spacing * waypoint_spacing
    return np.concatenate([actions[:, :2], np.cos(actions[:, 2:]), np.sin(actions[:, 2:])], axis=1)


def nwm_actions(traj: dict[str, np.ndarray], curr: int, len_traj_pred: int, metric_waypoint_spacing: float) -> np.ndarray:
    """NWM's ``_compute_actions`` (normalize on) with its ``angle_difference``: (L, 3) x, y, yaw."""
    yaw = traj["yaw"][curr:curr + len_traj_pred + 1]
    positions = traj["position"][curr:curr + len_traj_pred + 1]
    delta = yaw - yaw[0]
    delta = delta - 2 * np.pi * np.floor((delta + np.pi) / (2 * np.pi))
    actions = np.concatenate([to_local_coords(positions, positions[0], yaw[0]), delta[:, None]], axis=-1)[1:]
    actions[:, :2] /= metric_waypoint_spacing
    return actions


def nwm_build_index(traj_names: list[str], lengths: dict[str, int], context_size: int, len_traj_pred: int,
                    traj_stride: int, min_dist_cat: int, max_dist_cat: int) -> list[tuple[str, int, int, int]]:
    """NWM's ``BaseDataset._build_index`` samples."""
    samples = []
    for name in traj_names:
        for curr in range(context_size - 1, lengths[name] - len_traj_pred, traj_stride):
            samples.append((name, curr, max(min_dist_cat, -curr), min(max_dist_cat, lengths[name] - curr - 1)))
    return samples


def data_split_layout(root: Path, splits_dir: Path, train_fraction: float, seed: int) -> dict[str, list[str]]:
    """What their ``data_split.py -i root -d <name> -s fraction -o splits_dir`` writes: shuffled folder names,
    the first ``fraction`` train, the rest test, in ``splits_dir/<name>/{train,test}/traj_names.txt``."""
    import random

    names = [p.name for p in root.iterdir() if p.is_dir() and (p / "traj_data.pkl").exists()]
    random.Random(seed).shuffle(names)
    cut = int(train_fraction * len(names))
    splits = {"train": names[:cut], "test": names[cut:]}
    for split, listed in splits.items():
        (splits_dir / root.name / split).mkdir(parents=True)
        (splits_dir / root.name / split / "traj_names.txt").write_text("".join(f"{n}\n" for n in listed))
    return splits


@pytest.fixture
def gnm_dataset(tmp_path):
    """Five 80-frame trajectories (long enough for NWM's 64-frame evaluation) whose dataset.yaml
    spacing (0.2) differs from what the poses measure, and no splits of navwm's own."""
    root = tmp_path / "apartment-5"
    for k in range(5):
        T = 80 - 3 * k
        poses = make_poses(T, k)
        poses[:, 2] = np.cumsum(np.full(T, 0.3))  # yaw wraps past pi: angle differences must wrap too
        fmt.write_trajectory(root, f"traj_{k:05d}", np.zeros((T, 8, 8, 3), np.uint8), poses)
    fmt.DatasetInfo(fps=4.0, metric_waypoint_spacing=SPACING, image_size=[8, 8], source="test").write(root)
    return root


# --------------------------------------------------------------------------- labels


def test_vint_labels_equal_navwm_goal_samples(gnm_dataset):
    ws, len_traj_pred, max_dist = 2, 5, 10
    cfg = load_config(None, ["robot.image_size=8", f"policy.waypoint_spacing={ws}", f"policy.max_distance={max_dist}",
                             "policy.min_action_distance=1", "policy.max_action_distance=8"])
    names = fmt.list_trajectories(gnm_dataset)
    fmt.write_splits(gnm_dataset, {"train": names, "test": []})
    sampler = GoalSampler([gnm_dataset], "train", cfg, context=1, waypoints=len_traj_pred)
    rng = np.random.default_rng(0)
    checked = negatives = 0
    for _ in range(300):
        s = sampler.sample(rng)
        traj = sampler.trajectories[s.trajectory]
        t, T = int(s.context[-1]), len(traj.poses)
        if s.negative:  # their label for a negative: max_dist_cat; no waypoints learned
            assert s.distance == max_dist and not s.mask
            negatives += 1
            continue
        assert (s.goal_frame - t) % ws == 0 and s.distance == (s.goal_frame - t) // ws
        assert s.mask == (1 < s.distance < 8)
        if t + len_traj_pred * ws >= T:  # outside their index (end_time = T - len_traj_pred * ws)
            continue
        expected = vint_actions(their_traj_data(gnm_dataset, traj.name), t, len_traj_pred, ws, SPACING)
        np.testing.assert_allclose(s.waypoints, expected, atol=1e-5)
        checked += 1
    assert checked > 100 and negatives > 5


def test_nwm_labels_and_index_equal_navwm_windows(gnm_dataset):
    L = 8
    cfg = load_config(None, ["data.normalize=true", f"data.horizon={L}", "data.max_offset=20", "data.context=4"])
    ds = WindowDataset([gnm_dataset], None, cfg.data)
    lengths = {n: len(their_traj_data(gnm_dataset, n)["position"]) for n in fmt.list_trajectories(gnm_dataset)}
    theirs = nwm_build_index(list(lengths), lengths, context_size=4, len_traj_pred=L, traj_stride=1,
                             min_dist_cat=-64, max_dist_cat=64)  # their training index (traj_stride=1)
    ours = [(ds.trajs[k].name, t) for k, t in ds.index]
    assert ours == [(name, t) for name, t, _, _ in theirs]
    for i in range(0, len(ds), 7):
        w = ds.spec(i)
        assert list(w.context) == list(range(w.t - 3, w.t + 1))  # their context_times
        expected = nwm_actions(their_traj_data(gnm_dataset, w.name), w.t, L, SPACING)
        np.testing.assert_allclose(w.actions[:, :2], expected[:, :2], atol=1e-5)
        np.testing.assert_allclose(w.actions[:, 2], np.cos(expected[:, 2]), atol=1e-5)
        np.testing.assert_allclose(w.actions[:, 3], np.sin(expected[:, 2]), atol=1e-5)


# --------------------------------------------------------------------------- handing data to them


def test_export_config_gives_their_data_config_and_split_folders(gnm_dataset, tmp_path):
    splits = tmp_path / "data_splits"
    navwm("data", "split", str(gnm_dataset), "--splits", str(splits), "--test-fraction", "0.4")
    theirs = tmp_path / "data_config.yaml"
    theirs.write_text("# data specific params\nrecon:\n  metric_waypoint_spacing: 0.25 # metres\n")
    r = navwm("data", "export-config", str(gnm_dataset), "--splits", str(splits), "--data-config", str(theirs), "--json")
    found = json.loads(r.stdout)
    assert found["added"] is True and found["data_config"] == {"apartment-5": {"metric_waypoint_spacing": SPACING}}
    text = theirs.read_text()
    assert text.startswith("# data specific params\nrecon:\n  metric_waypoint_spacing: 0.25 # metres\n")  # comments kept
    assert yaml.safe_load(text) == {"recon": {"metric_waypoint_spacing": 0.25}, "apartment-5": {"metric_waypoint_spacing": SPACING}}
    entry = found["vint_datasets"]["apartment-5"]
    assert Path(entry["data_folder"]) == gnm_dataset.resolve()
    for split in ("train", "test"):  # their loaders open data_split_folder/traj_names.txt
        listed = (Path(entry[split]) / "traj_names.txt").read_text().split()
        assert listed == fmt.read_split(gnm_dataset, split, splits)
        assert found["nwm_datasets"]["apartment-5"][split] == entry[split]
    assert not navwm("data", "export-config", str(gnm_dataset), "--splits", str(splits), "--data-config", str(theirs),
                     "--json").stdout.count('"added": true')
    assert theirs.read_text() == text  # a second export changes nothing
    theirs.write_text(text.replace(f"metric_waypoint_spacing: {SPACING}", "metric_waypoint_spacing: 0.3"))
    r = navwm("data", "export-config", str(gnm_dataset), "--splits", str(splits), "--data-config", str(theirs), check=False)
    assert r.returncode == 1 and "already lists 'apartment-5' with metric_waypoint_spacing 0.3" in r.stderr


def test_nwm_eval_files_are_their_index_format(gnm_dataset, tmp_path):
    splits = tmp_path / "nwm" / "data_splits"
    navwm("data", "split", str(gnm_dataset), "--splits", str(splits), "--test-fraction", "0.7", "--seed", "3")
    test_dir = splits / "apartment-5" / "test"
    test_names = (test_dir / "traj_names.txt").read_text().split()
    assert len(test_names) >= 2
    r = navwm("data", "nwm-eval", str(gnm_dataset), "--splits", str(splits), "--json")
    written = json.loads(r.stdout)
    lengths = {n: len(their_traj_data(gnm_dataset, n)["position"]) for n in test_names}

    class NoGlobals(pickle.Unpickler):
        def find_class(self, module, name):
            raise AssertionError(f"their index pickles hold only tuples of str and int, not {module}.{name}")

    def load(name: str) -> list:
        with open(test_dir / name, "rb") as f:
            return NoGlobals(f).load()

    rollout_names = (test_dir / "rollout_traj_names.txt").read_text().split()
    assert set(rollout_names) <= set(test_names) and written["rollout_traj_names.txt"] == len(rollout_names)
    time_index, rollout_index, nav_index = load("time.pkl"), load("rollout.pkl"), load("navigation_eval.pkl")
    assert set(time_index) == set(nwm_build_index(test_names, lengths, 4, 64, 8, -64, 64))  # fewer than 500: all
    assert set(rollout_index) == set(nwm_build_index(rollout_names, lengths, 4, 64, 8, -64, 64))
    assert set(nav_index) == set(nwm_build_index(rollout_names, lengths, 4, 8, 8, 8, 8))
    for entries in (time_index, rollout_index, nav_index):
        assert entries and all(type(e) is tuple and [type(v) for v in e] == [str, int, int, int] for e in entries)
    for name, t, _lo, _hi in time_index:  # what their EvalDataset reads exists
        assert t - 3 >= 0 and t + 64 <= lengths[name] - 1
    short = navwm("data", "nwm-eval", str(gnm_dataset), "--splits", str(splits), "--len-traj-pred", "90", check=False)
    assert short.returncode == 1 and "(4 context + 90 predicted" in short.stderr


def test_split_warns_about_their_stale_caches(gnm_dataset, tmp_path):
    splits = tmp_path / "data_splits"
    navwm("data", "split", str(gnm_dataset), "--splits", str(splits))
    cache = splits / "apartment-5" / "train" / "dataset_dist_0_to_20_context_temporal_n5_slack_0.pkl"
    cache.write_bytes(b"")
    assert "cache" not in navwm("data", "split", str(gnm_dataset), "--splits", str(splits)).stderr  # nothing changed
    fmt.write_trajectory(gnm_dataset, "traj_00005", np.zeros((6, 8, 8, 3), np.uint8), make_poses(6, 5))  # it grows
    r = navwm("data", "split", str(gnm_dataset), "--splits", str(splits))
    assert "visualnav-transformer cache" in r.stderr and str(cache) in r.stderr


# --------------------------------------------------------------------------- navwm on their layout


def test_navwm_trains_and_evaluates_on_their_data_split_layout(tiny_dataset, tmp_path):
    """The conftest dataset with its own splits removed and theirs written as data_split.py writes them."""
    import shutil

    shutil.rmtree(fmt.splits_dir(tiny_dataset))
    splits = tmp_path / "data_splits"
    theirs = data_split_layout(tiny_dataset, splits, 0.67, seed=1)  # 2 train, 1 test
    no_depth = "model.codec_options={factor: 4, with_depth: false}"
    with pytest.raises(Exception, match="split file missing"):
        train_tiny(tiny_dataset, tmp_path / "nowhere", no_depth)
    run = train_tiny(tiny_dataset, tmp_path / "run", no_depth, f"data.splits_dir={json.dumps(str(splits))}")
    from navwm_cli.config import load_config as load
    from navwm_cli.training.world import WorldModelTask

    task = WorldModelTask(load(None, [*TINY, no_depth, f"data.splits_dir={json.dumps(str(splits))}"]), [tiny_dataset])
    assert sorted({t.name for t in task.windows.trajs}) == sorted(theirs["train"])
    tiny = [a for o in (*TINY, no_depth) for a in ("--set", o)]
    r = navwm("pretrain", "--data", str(tiny_dataset), "--splits", str(splits), "--out", str(tmp_path / "p"),
              "--dry-run", "--json", *tiny)
    assert json.loads(r.stdout)["windows"] == len(task.windows)
    r = navwm("finetune", "--from", str(run), "--data", str(tiny_dataset), "--splits", str(splits),
              "--out", str(tmp_path / "f"), "--dry-run", "--json")
    assert json.loads(r.stdout)["windows"] == len(task.windows)
    from navwm_cli.training.world import finetune_setup

    assert finetune_setup(run, None, None, [])[0].data.splits_dir is None  # the pretraining run's is not inherited
    r = navwm("evaluate", "generation", "--checkpoint", str(run), "--data", str(tiny_dataset), "--splits", str(splits),
              "--metrics", "psnr", "--out", str(tmp_path / "gen"), "--json")
    report = json.loads(r.stdout)
    [test_name] = theirs["test"]
    T = len(fmt.read_poses(tiny_dataset / test_name))
    assert report["windows"] == len(range(0, T - 11, 8)) and report["settings"]["splits"] == str(splits)
    r = navwm("policy", "train", "--data", str(tiny_dataset), "--splits", str(splits), "--out", str(tmp_path / "gnm"),
              "--dry-run", "--json", "--set", "robot.image_size=16")
    frames = sum(len(fmt.read_poses(tiny_dataset / n)) - 2 for n in theirs["train"])  # waypoint_spacing 2
    assert json.loads(r.stdout)["frames"] == frames
    r = navwm("evaluate", "distance", "--checkpoint", "pixels", "--data", str(tiny_dataset), "--splits", str(splits),
              "--pairs", "16", "--json")
    assert json.loads(r.stdout)[0]["checkpoint"] == "pixels"
    assert json.loads(navwm("data", "check", str(tiny_dataset), "--splits", str(splits), "--json").stdout)["ok"]
    r = navwm("evaluate", "distance", "--checkpoint", "pixels", "--data", str(tiny_dataset), "--pairs", "16", check=False)
    assert r.returncode == 1 and "split file missing" in r.stderr  # without --splits: navwm's own, absent
