import pickle
import shutil

import numpy as np
import pytest

from navwm_cli.data import format as fmt
from navwm_cli.data.check import check_dataset


def test_clean_dataset_passes(tiny_dataset):
    report = check_dataset(tiny_dataset)
    assert report.ok, (report.bad, report.problems)
    assert report.trajectories == 3 and report.frames == 20 + 25 + 30


def test_each_bad_trajectory_is_named_with_its_reason(tiny_dataset, tmp_path):
    bad = tmp_path / "broken"
    shutil.copytree(tiny_dataset, bad)
    (bad / "traj_00000" / "7.jpg").unlink()  # a missing frame
    pos, yaw = fmt.read_traj_data(bad / "traj_00001")
    pos[4, 1] = np.nan  # a NaN pose
    with open(bad / "traj_00001" / "traj_data.pkl", "wb") as f:
        pickle.dump({"position": pos, "yaw": yaw}, f)

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    with open(bad / "traj_00002" / "traj_data.pkl", "wb") as f:  # a malicious pickle
        pickle.dump({"position": Evil(), "yaw": yaw}, f)
    report = check_dataset(bad)
    assert not report.ok
    assert set(report.bad) == {"traj_00000", "traj_00001", "traj_00002"}
    assert "frame(s) missing, first 7.jpg" in report.bad["traj_00000"][0]
    assert "position has non-finite values at steps [4]" in report.bad["traj_00001"][0]
    assert "refused to unpickle global builtins.print" in report.bad["traj_00002"][0]


def test_corrupt_image_depth_and_splits(tiny_dataset):
    (tiny_dataset / "traj_00000" / "3.jpg").write_bytes(b"not a jpeg")
    np.savez_compressed(tiny_dataset / "traj_00001" / "depth.npz", depth=np.zeros((2, 16, 16), np.float16))
    (tiny_dataset / "splits" / "test" / "traj_names.txt").write_text("traj_00002\ntraj_99999\ntraj_00000\n")
    report = check_dataset(tiny_dataset)
    assert "3.jpg cannot be decoded" in report.bad["traj_00000"][0]
    assert "depth.npz is (2, 16, 16)" in report.bad["traj_00001"][0]
    assert any("unknown trajectories, e.g. 'traj_99999'" in p for p in report.problems)
    assert any("'traj_00000' is in both train and test" in p for p in report.problems)


def test_extra_frames_and_image_size_mismatch(tiny_dataset):
    shutil.copy(tiny_dataset / "traj_00000" / "0.jpg", tiny_dataset / "traj_00000" / "20.jpg")
    fmt.DatasetInfo(image_size=[32, 32]).write(tiny_dataset)
    report = check_dataset(tiny_dataset)
    assert "21 frames but 20 poses" in report.bad["traj_00000"][0]
    assert any("dataset.yaml says image_size [32, 32]" in r for r in report.bad["traj_00001"])


def test_public_layout_without_yaml_or_splits(tiny_dataset):
    (tiny_dataset / "dataset.yaml").unlink()
    shutil.move(tiny_dataset / "splits", tiny_dataset.parent / "data_splits")
    report = check_dataset(tiny_dataset)
    assert report.ok and len(report.warnings) == 2
    assert check_dataset(tiny_dataset, tiny_dataset.parent / "data_splits").ok


def _break(root, case):
    """One of the ways a dataset can go wrong that training must refuse before its first step."""
    train, test = "traj_00000", "traj_00002"  # tiny_dataset: traj 0-1 train, 2 test
    if case == "missing frame (train)":
        (root / train / "3.jpg").unlink()
        return train, "frame(s) missing, first 3.jpg"
    if case == "missing frame (test)":
        (root / test / "5.jpg").unlink()
        return test, "frame(s) missing, first 5.jpg"
    pos, yaw = fmt.read_traj_data(root / train)
    if case == "NaN position":
        pos[4, 0] = np.nan
        data = {"position": pos, "yaw": yaw}
    elif case == "Habitat (T, 3) position":
        data = {"position": np.concatenate([pos, np.zeros((len(pos), 1))], axis=1), "yaw": yaw[:, None]}
    elif case == "traj_data.pkl missing (test)":
        (root / test / "traj_data.pkl").unlink()
        return test, "traj_data.pkl: missing"
    elif case == "forbidden global (test)":
        import os

        data, train = {"position": os.system, "yaw": yaw}, test
    else:  # truncated depth
        depth = root / train / fmt.DEPTH_FILE
        depth.write_bytes(depth.read_bytes()[:200])
        return train, "depth.npz cannot be read"
    with open(root / train / "traj_data.pkl", "wb") as f:
        pickle.dump(data, f)
    reason = {"NaN position": "position has non-finite values at steps [4]",
              "Habitat (T, 3) position": "position is (T, 3), expected (T, 2) planar",
              "forbidden global (test)": "posix.system"}[case]
    return train, reason


CASES = ["missing frame (train)", "missing frame (test)", "NaN position", "Habitat (T, 3) position",
         "traj_data.pkl missing (test)", "forbidden global (test)", "truncated depth"]


@pytest.mark.parametrize("case", CASES)
def test_training_refuses_what_data_check_refuses(tiny_dataset, tmp_path, case):
    from navwm_cli.data.check import validate_for_training
    from navwm_cli.errors import DataError

    bad = tmp_path / "bad"
    shutil.copytree(tiny_dataset, bad)
    name, reason = _break(bad, case)
    with pytest.raises(DataError, match="1 trajectories cannot be trained on") as exc:
        validate_for_training([bad])
    assert f"{bad / name}: " in str(exc.value) and reason in str(exc.value)
    assert not check_dataset(bad).ok  # and `navwm data check` says so too
    validate_for_training([tiny_dataset])  # the intact copy passes


def test_pretrain_stops_on_a_bad_dataset_before_the_first_step(tiny_dataset, tmp_path):
    from .helpers import navwm

    bad = tmp_path / "bad"
    shutil.copytree(tiny_dataset, bad)
    _break(bad, "NaN position")
    r = navwm("pretrain", "--data", str(bad), "--out", str(tmp_path / "run"), "--steps", "2", check=False)
    assert r.returncode == 1 and "cannot be trained on" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "checkpoints").exists()
