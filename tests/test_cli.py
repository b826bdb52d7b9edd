"""The real `navwm` entry point, run as a subprocess on tiny inputs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navwm_cli.data import format as fmt
from navwm_cli.data.collect import parse_scenes
from navwm_cli.errors import DataError

from .helpers import navwm

SMALL = ["--set", "robot.image_size=32", "--set", "collect.max_steps=30"]


def test_version_and_help():
    assert navwm("--version").stdout.strip().startswith("navwm 0.")
    helptext = navwm("--help").stdout
    for word in ("collect", "data", "episodes", "demo", "plugins", "Data", "Use", "Plugins"):
        assert word in helptext
    assert "Usage" in navwm("-h").stdout
    assert "poses [x, y, yaw] relative" in navwm("generate", "--help", env={"COLUMNS": "200"}).stdout  # not eaten as markup


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["collect", "--out", "x", "--set", "collect.trajectoris=3"], "did you mean 'collect.trajectories'?"),
        (["collect", "--out", "x", "--set", "robot.image_size=big"], "robot.image_size: got 'big', expected an int (square frames) or HEIGHTxWIDTH such as 48x64"),
        (["collect", "--out", "x", "--scene", "kitchen-3"], "unknown scene 'kitchen-3'"),
        (["collect", "--out", "x", "-c", "nonexistent.yaml"], "config file 'nonexistent.yaml' not found"),
        (["data", "check", "/nonexistent/dataset"], "dataset directory does not exist"),
        (["episodes", "--out", "x", "--task", "dance"], "--task 'dance': expected image, point or language"),
    ],
)
def test_user_errors_are_one_line_and_exit_1(args, message, tmp_path):
    r = navwm(*args, check=False, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert message in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_collect_then_check(tmp_path):
    out = tmp_path / "apt"
    r = navwm("collect", "--scene", "apartment-3", "-n", "3", "-j", "0", "--out", str(out), "--json", *SMALL)
    [result] = json.loads(r.stdout)
    assert result["trajectories"] == 3 and 0.02 < result["metric_waypoint_spacing"] < 0.2  # detours stop and turn
    for f in ("dataset.yaml", "preview.png", "contact_sheet.png", "splits/train/traj_names.txt"):
        assert (out / f).exists(), f
    names = fmt.list_trajectories(out)
    assert names == ["traj_00000", "traj_00001", "traj_00002"]
    T = len(fmt.read_poses(out / names[0]))
    assert fmt.read_depth(out / names[0]).shape == (T, 32, 32)
    assert fmt.load_frame(out / names[0], T - 1).shape == (32, 32, 3)
    meta = json.loads((out / names[0] / "meta.json").read_text())
    assert meta["collisions"] == 0 and meta["frames"] == T
    check = json.loads(navwm("data", "check", str(out), "--json").stdout)
    assert check["ok"] and check["trajectories"] == 3
    # a broken copy is reported trajectory by trajectory, exit 1
    (out / names[1] / "2.jpg").unlink()
    r = navwm("data", "check", str(out), check=False)
    assert r.returncode == 1 and "traj_00001" in r.stdout and "missing" in r.stdout
    # resuming with different settings is refused
    r = navwm("collect", "--scene", "apartment-3", "-n", "4", "--out", str(out), "--set", "robot.image_size=48", check=False)
    assert r.returncode == 1 and "robot.image_size=32" in r.stderr


def test_killed_collect_resumes_to_the_same_dataset(tmp_path):
    """Kill a collection mid-way, rerun it: nothing partial, and identical to an uninterrupted run."""
    killed, fresh = tmp_path / "killed", tmp_path / "fresh"
    args = ["collect", "--scene", "apartment-5", "-n", "12", "-j", "0", *SMALL]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "navwm_cli", *args, "--out", str(killed)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 60
    while time.time() < deadline and len(list(killed.glob("traj_*"))) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = fmt.list_trajectories(killed)
    assert 3 <= len(done) < 12
    for name in done:  # everything visible is complete
        assert fmt.count_frames(killed / name) == len(fmt.read_poses(killed / name))
    # the killed run wrote no dataset.yaml yet, but its settings were recorded when it started
    for other in ("collect.seed=1", "robot.image_size=48"):
        r = navwm(*args, "--out", str(killed), "--set", other, check=False)
        assert r.returncode == 1 and "use another --out" in r.stderr and other.split("=")[0] in r.stderr, r.stderr
    assert fmt.list_trajectories(killed) == done
    navwm(*args, "--out", str(killed))
    navwm(*args, "--out", str(fresh))
    assert not [p for p in killed.iterdir() if p.name.startswith(".tmp-")]
    assert fmt.list_trajectories(killed) == fmt.list_trajectories(fresh) == [f"traj_{i:05d}" for i in range(12)]
    for name in fmt.list_trajectories(fresh):
        np.testing.assert_array_equal(fmt.read_poses(killed / name), fmt.read_poses(fresh / name))
    assert (killed / "splits/test/traj_names.txt").read_text() == (fresh / "splits/test/traj_names.txt").read_text()


def test_multi_scene_parallel_collect(tmp_path):
    out = tmp_path / "corpus"
    r = navwm("collect", "--scenes", "0-1", "-n", "2", "-j", "2", "--out", str(out), "--json", *SMALL)
    assert [x["scene"] for x in json.loads(r.stdout)] == ["apartment-0", "apartment-1"]
    splits = {}
    for scene in ("apartment-0", "apartment-1"):
        assert fmt.list_trajectories(out / scene) == ["traj_00000", "traj_00001"]
        info = fmt.DatasetInfo.read(out / scene)
        assert info.scene == info.extra["collect"]["scene"] == scene  # not the config's default scene
        assert json.loads((out / scene / ".navwm-collect.json").read_text())["collect"]["scene"] == scene
        splits[scene] = fmt.read_splits(fmt.splits_dir(out / scene))
    # grown, every scene keeps every trajectory's split
    navwm("collect", "--scenes", "0-1", "-n", "4", "-j", "0", "--out", str(out), *SMALL)
    for scene, before in splits.items():
        after = fmt.read_splits(fmt.splits_dir(out / scene))
        assert set(before["test"]) <= set(after["test"]) and set(before["train"]) <= set(after["train"])
        assert sorted(after["train"] + after["test"]) == [f"traj_{i:05d}" for i in range(4)]
        assert fmt.DatasetInfo.read(out / scene).extra["collect"]["scene"] == scene


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_parallel_collect_leaves_no_workers(tmp_path):
    """SIGKILL the collecting process while its workers render long trajectories: they die with it
    at once (without the parent-death signal each finished its trajectory first, then lingered)."""
    out = tmp_path / "par"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "navwm_cli", "collect", "--scene", "apartment-5", "-n", "8", "-j", "2",
                             "--out", str(out), "--set", "robot.image_size=256", "--set", "collect.min_steps=300",
                             "--set", "collect.max_steps=400"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    deadline = time.time() + 120
    workers: list[int] = []
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.1)
        workers = [k for k in _children(proc.pid) if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
    assert len(workers) == 2
    time.sleep(6)  # the workers are inside their first trajectories (8 of 300-400 steps at 256 px)
    assert all(map(_alive, workers))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 2
    while time.time() < deadline and any(map(_alive, workers)):
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)]


def test_parse_scenes():
    assert parse_scenes("0-2,7,apartment-9") == ["apartment-0", "apartment-1", "apartment-2", "apartment-7", "apartment-9"]
    with pytest.raises(DataError, match="runs backwards"):
        parse_scenes("5-2")


def test_episodes_command(tmp_path):
    out = tmp_path / "eps"
    r = navwm("episodes", "--scene", "apartment-2", "--task", "image", "-n", "3", "--out", str(out), "--json", *SMALL[:2])
    eps = json.loads(r.stdout)
    assert len(eps) == 3 and all(e["task"] == "image" for e in eps)
    assert sorted(p.name for p in (out / "goals").iterdir()) == sorted(f"{e['episode_id']}.png" for e in eps)
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(line)["episode_id"] for line in lines] == [e["episode_id"] for e in eps]
    again = json.loads(navwm("episodes", "--scene", "apartment-2", "--task", "image", "-n", "3", "--out", str(out), "--json", *SMALL[:2]).stdout)
    assert again == eps  # seeded: the same list twice


def test_demo_quick(tmp_path):
    """Every stage of the demo runs: collect, fine-tune the shipped model, evaluate, report."""
    r = navwm("demo", "--quick", "--out", str(tmp_path / "demo"), env={"COLUMNS": "80"})
    assert "data check: ok" in r.stdout
    demo = tmp_path / "demo"
    assert (demo / "data" / "apartment-7" / "preview.png").exists()
    assert (demo / "finetune" / "checkpoints" / "latest").exists()
    records = [json.loads(line) for line in (demo / "navigation" / "records.jsonl").read_text().splitlines()]
    assert sorted({(r["method"], r["task"]) for r in records}) == sorted(
        [(m, t) for m in ("wm-ft+policy", "blind+policy", "warp+policy", "oracle+policy", "baseline")
         for t in ("image", "point", "language")]
        + [("policy", "image")])  # the goal-network policy has image goals only
    report = json.loads((demo / "navigation" / "report.json").read_text())
    assert report["methods"] == ["wm-ft+policy", "blind+policy", "warp+policy", "oracle+policy", "policy", "baseline"]
    image = [r for r in records if r["task"] == "image" and r["method"].endswith("+policy")]
    assert image and all("proposal_plans" in r for r in image)  # every planner had the goal network's proposal
    table = r.stdout[r.stdout.index("closed-loop navigation"):]
    assert "\u2026" not in table and "..." not in table  # nothing cut at 80 columns
    rows = [line.split() for line in table.splitlines() if line.split()[:1] in (["image"], ["point"], ["language"])]
    assert [row[0] for row in rows][::5] == ["image", "image", "point", "language"]  # the headline's task order
    assert len(rows) == 16 and all(len(row) == 10 and row[4].startswith("[") and row[5].endswith("]") for row in rows)
    assert "1 episode(s) a cell tell these methods apart little" in r.stdout


def test_an_out_that_is_a_file_gets_one_line_not_a_traceback(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    for args in (["collect", "--scene", "apartment-7", "--trajectories", "1"],
                 ["evaluate", "navigation", "--method", "baseline", "--task", "point", "--episodes", "1"]):
        r = navwm(*args, "--out", str(blocker), check=False)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert f"{blocker}: File exists (a file is in the way of a directory" in " ".join(r.stderr.split())
    assert blocker.read_text() == "not a directory"


def test_one_name_per_flag_and_the_old_spellings_still_parse(tmp_path):
    """--init, --execute-steps, --text-scorer (and serve's --image-scorer...) are the names; --planner,
    --execute, --language-scorer and --scorer-* still work for one release, hidden from --help."""
    helps = {cmd: " ".join(navwm(*cmd.split(), "--help", env={"COLUMNS": "200"}).stdout.split())
             for cmd in ("evaluate navigation", "serve")}
    for name in ("--init", "--execute-steps", "--image-scorer", "--text-scorer", "--point-scorer"):
        assert name in helps["evaluate navigation"], name
    for name in ("--execute-steps", "--image-scorer", "--text-scorer", "--point-scorer"):
        assert name in helps["serve"], name
    for old in ("--planner", "--execute ", "--language-scorer", "--scorer-text", "--scorer-image"):
        assert all(old not in h for h in helps.values()), old
    out = tmp_path / "nav"
    navwm("evaluate", "navigation", "--method", "baseline", "--task", "point", "--episodes", "1", "--max-steps", "4",
          "--planner", "random", "--execute", "2", "--language-scorer", "point", "--out", str(out), "--json")
    record = json.loads((out / "records.jsonl").read_text().splitlines()[0])
    assert record["steps"] <= 4
    r = navwm("evaluate", "navigation", "--protocol", "apartments-v1", "--method", "baseline", "--planner", "random",
              "--out", str(tmp_path / "p"), check=False)
    assert r.returncode == 1 and "--planner: fixed by --protocol" in r.stderr
