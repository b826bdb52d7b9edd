"""Validation of any GNM-format dataset, ours or public.

Each trajectory is checked on its own and reported by name and reason, so one
bad trajectory never hides the others.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from navwm_cli.data import format as fmt
from navwm_cli.errors import DataError


@dataclass
class CheckReport:
    root: str
    trajectories: int = 0
    frames: int = 0
    bad: dict[str, list[str]] = field(default_factory=dict)  # trajectory -> reasons
    problems: list[str] = field(default_factory=list)  # dataset-level problems
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.bad and not self.problems


def check_trajectory(traj_dir: Path, expect_size: tuple[int, int] | None = None,
                     decode: bool = True) -> tuple[list[str], int]:
    """Reasons ``traj_dir`` is bad (empty when it is fine) and its number of frames.

    ``decode=False`` is the quick check training runs before its first step: poses, every frame
    present, the first frame and the depth archive's directory readable, but not every JPEG
    decoded nor every depth value read (a corrupt frame later still fails naming its file).
    """
    reasons: list[str] = []
    try:
        position, yaw = fmt.read_traj_data(traj_dir)
    except DataError as exc:
        return [str(exc).replace(str(traj_dir) + "/", "")], 0
    n_poses = len(position)
    if n_poses == 0:
        reasons.append("traj_data.pkl has no poses")
    if not np.isfinite(position).all():
        bad_rows = np.where(~np.isfinite(position).all(axis=1))[0]
        reasons.append(f"position has non-finite values at steps {bad_rows[:5].tolist()}")
    if not np.isfinite(yaw).all():
        reasons.append(f"yaw has non-finite values at steps {np.where(~np.isfinite(yaw))[0][:5].tolist()}")
    jpgs = {p.name for p in traj_dir.glob("*.jpg")}
    n_frames = fmt.consecutive_frames(jpgs)
    missing = [i for i in range(n_poses) if f"{i}.jpg" not in jpgs]
    if missing:
        reasons.append(f"{len(missing)} frame(s) missing, first {missing[0]}.jpg, for {n_poses} poses")
    elif n_frames != n_poses:
        reasons.append(f"{n_frames} frames but {n_poses} poses")
    sizes: set[tuple[int, int]] = set()
    for i in range(min(n_frames, n_poses) if decode else min(n_frames, n_poses, 1)):
        path = fmt.frame_path(traj_dir, i)
        try:
            with Image.open(path) as im:
                im.load()
                sizes.add((im.height, im.width))
        except Exception as exc:  # PIL raises many types for corrupt files
            reasons.append(f"{path.name} cannot be decoded ({exc.__class__.__name__})")
            break
    if len(sizes) > 1:
        reasons.append(f"frames differ in size: {sorted(sizes)}")
    elif sizes and expect_size is not None and sizes != {tuple(expect_size)}:
        reasons.append(f"frames are {sizes.pop()} but dataset.yaml says image_size {list(expect_size)}")
    if (traj_dir / fmt.DEPTH_FILE).exists() and not decode:  # the archive's directory only
        try:
            with zipfile.ZipFile(traj_dir / fmt.DEPTH_FILE):
                pass
        except (OSError, zipfile.BadZipFile) as exc:
            reasons.append(f"depth.npz cannot be read ({exc.__class__.__name__}: {exc})")
    elif (traj_dir / fmt.DEPTH_FILE).exists():
        try:
            depth = fmt.read_depth(traj_dir)
            assert depth is not None
            frame_hw = next(iter(sizes)) if len(sizes) == 1 else None
            if depth.shape[0] != n_poses or (frame_hw is not None and depth.shape[1:] != frame_hw):
                reasons.append(f"depth.npz is {depth.shape}, expected ({n_poses}, H, W) matching the frames")
            elif not np.isfinite(depth).all() or (depth < 0).any():
                reasons.append("depth.npz has non-finite or negative values")
        except Exception as exc:  # a corrupt npz raises zipfile/ValueError/KeyError
            reasons.append(f"depth.npz cannot be read ({exc.__class__.__name__}: {exc})")
    if (traj_dir / fmt.META_FILE).exists():
        try:
            json.loads((traj_dir / fmt.META_FILE).read_text())
        except ValueError as exc:
            reasons.append(f"meta.json is not valid JSON ({exc})")
    return reasons, min(n_frames, n_poses)


def check_dataset(
    root: str | Path,
    splits_root: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> CheckReport:
    """Check layout, poses, frames, depth and splits of the dataset at ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset directory does not exist")
    report = CheckReport(str(root))
    info = fmt.DatasetInfo.read(root)
    if not (root / fmt.DATASET_YAML).exists():
        report.warnings.append("no dataset.yaml (fps and metric_waypoint_spacing unknown; fine for public data)")
    expect = tuple(info.image_size) if info.image_size else None
    # Every directory that looks like a trajectory (has frames or poses) is checked.
    candidates = sorted(
        (p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and p.name != "splits"),
        key=lambda p: fmt.natural_key(p.name),
    )
    leftovers = [p.name for p in root.iterdir() if p.name.startswith(fmt.TMP_PREFIX)]
    if leftovers:
        report.warnings.append(f"{len(leftovers)} unfinished temporary write(s), e.g. {leftovers[0]} (rerun collect)")
    names = []
    for i, traj in enumerate(candidates):
        if not (traj / fmt.TRAJ_DATA).exists() and not any(traj.glob("*.jpg")):
            continue
        names.append(traj.name)
        reasons, n = check_trajectory(traj, expect)  # type: ignore[arg-type]
        report.frames += n
        if reasons:
            report.bad[traj.name] = reasons
        if progress is not None:
            progress(i + 1, len(candidates))
    report.trajectories = len(names)
    if not names:
        report.problems.append("no trajectories found (directories with traj_data.pkl and 0.jpg ...)")
    _check_splits(root, splits_root, set(names), report)
    return report


def _check_splits(root: Path, splits_root: str | Path | None, names: set[str], report: CheckReport) -> None:
    try:
        base = fmt.split_folder(root, splits_root)
    except DataError as exc:  # --splits given, and it holds no splits of this dataset
        report.problems.append(str(exc))
        return
    if not base.exists():
        report.warnings.append(f"no splits at {base} (create them with `navwm data split {root}`)")
        return
    seen: dict[str, str] = {}
    for split in fmt.SPLITS:
        try:
            listed = fmt.read_split(root, split, splits_root)
        except DataError as exc:
            report.problems.append(str(exc))
            continue
        unknown = [n for n in listed if n not in names]
        if unknown:
            report.problems.append(f"split {split} lists {len(unknown)} unknown trajectories, e.g. {unknown[0]!r}")
        for n in listed:
            if n in seen and seen[n] != split:
                report.problems.append(f"trajectory {n!r} is in both {seen[n]} and {split}")
            seen[n] = split
    unlisted = sorted(names - set(seen))
    if unlisted:
        report.warnings.append(f"{len(unlisted)} trajectories are in no split, e.g. {unlisted[0]!r}")


def validate_for_training(roots: list[Path], splits_root: str | Path | None = None) -> None:
    """Refuse, before any step, datasets with trajectories that training would choke on.

    The quick form of ``navwm data check`` (``check_trajectory(decode=False)``) over every
    trajectory of every root, whatever its split (the probe reads the test split; the splits are
    read from ``splits_root`` as :func:`~navwm_cli.data.format.split_folder` finds them); one error
    names up to five bad trajectories and their reasons.
    """
    bad: list[str] = []
    count = 0
    for root in roots:
        info = fmt.DatasetInfo.read(root)
        expect = tuple(info.image_size) if info.image_size else None
        names = fmt.list_trajectories(root)
        for listed in fmt.read_splits(fmt.split_folder(root, splits_root)).values():
            names += listed  # a split may name a trajectory whose traj_data.pkl is gone
        for name in dict.fromkeys(names):
            reasons, _ = check_trajectory(root / name, expect, decode=False)  # type: ignore[arg-type]
            if reasons:
                count += 1
                if len(bad) < 5:
                    bad.append(f"{root / name}: {'; '.join(reasons)}")
    if count:
        more = f" (and {count - len(bad)} more)" if count > len(bad) else ""
        raise DataError(f"{count} trajectories cannot be trained on{more}: " + " | ".join(bad)
                        + ". Run `navwm data check DATASET` for the full report")
