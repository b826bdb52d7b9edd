import pickle
import shutil

import numpy as np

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
