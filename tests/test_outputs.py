"""Outputs that cannot be written: a read-only mount, a full disk, a file where a directory goes.

Root ignores file modes, so the read-only and full cases use a real read-only bind mount and a
small tmpfs in a private mount namespace (``unshare -m``), skipped where that is not permitted.
Each case must give one line naming the output, exit 1, and leave nothing half-written.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

NAVWM = [sys.executable, "-m", "navwm_cli"]
TINY = ["--set", "robot.image_size=32", "--set", "collect.workers=0", "--set", "collect.min_steps=20",
        "--set", "collect.max_steps=30"]

pytestmark = pytest.mark.skipif(shutil.which("unshare") is None or not sys.platform.startswith("linux"),
                                reason="needs unshare(1) and tmpfs")


def in_private_mounts(tmp_path: Path, setup: str, *commands: list[str]) -> list[subprocess.CompletedProcess]:
    """Run ``setup`` (mount commands) and then each command in one private mount namespace."""
    import shlex

    script = tmp_path / "run.sh"
    lines = ["set -e", setup, "set +e"]
    for i, cmd in enumerate(commands):
        lines.append(f"{shlex.join(cmd)} > {tmp_path}/out{i} 2> {tmp_path}/err{i}; echo $? > {tmp_path}/rc{i}")
    script.write_text("\n".join(lines) + "\n")
    r = subprocess.run(["unshare", "-m", "bash", str(script)], capture_output=True, text=True)
    if r.returncode != 0 and ("unshare failed" in r.stderr or "mount:" in r.stderr or "not permitted" in r.stderr):
        pytest.skip(f"no private mounts here: {r.stderr.strip()[:200]}")
    return [subprocess.CompletedProcess(c, int((tmp_path / f"rc{i}").read_text()), (tmp_path / f"out{i}").read_text(),
                                        (tmp_path / f"err{i}").read_text()) for i, c in enumerate(commands)]


def one_line_error(r: subprocess.CompletedProcess, *words: str) -> str:
    lines = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-2000:]
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_read_only_outputs_and_files_in_the_way_give_one_line(tmp_path, tiny_dataset):
    ro = tmp_path / "ro"
    ro.mkdir()
    afile = tmp_path / "afile"
    afile.write_text("not a directory")
    nav = ["evaluate", "navigation", "--method", "baseline", "--task", "point", "--episodes", "1"]
    pre = ["pretrain", "--data", str(tiny_dataset), "--steps", "1", "--set", "robot.image_size=16",
           "--set", "model.overrides={channels: [8, 16], attention_levels: [false, true], heads: 2, norm_groups: 4, "
                    "cross_attention_dim: 16}", "--set", "train.batch_size=2", "--set", "train.latent_cache=false"]
    results = in_private_mounts(
        tmp_path, f"mount --bind -o ro {ro} {ro}",
        [*NAVWM, "collect", "-n", "1", "--out", str(ro / "ds"), *TINY],
        [*NAVWM, "collect", "-n", "1", "--out", str(afile), *TINY],
        [*NAVWM, *nav, "--out", str(ro / "nav")],
        [*NAVWM, *nav, "--out", str(afile)],
        [*NAVWM, *pre, "--out", str(ro / "run")],
        [*NAVWM, *pre, "--out", str(afile)],
    )
    one_line_error(results[0], str(ro / "ds"), "read-only")
    one_line_error(results[1], str(afile), "in the way")
    one_line_error(results[2], str(ro / "nav"), "read-only")
    one_line_error(results[3], str(afile), "in the way")
    one_line_error(results[4], str(ro / "run"), "read-only")
    one_line_error(results[5], str(afile), "in the way")
    assert afile.read_text() == "not a directory"


def test_a_full_disk_while_collecting_keeps_the_finished_trajectories_and_no_partial_one(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    out = full / "ds"
    check = [*NAVWM, "data", "check", str(out), "--json"]
    results = in_private_mounts(tmp_path, f"mount -t tmpfs -o size=160k tmpfs {full}",
                                [*NAVWM, "collect", "-n", "8", "--out", str(out), *TINY],
                                ["bash", "-c", f"ls -A {out}"], check)
    line = one_line_error(results[0], str(out), "could not write trajectory", "disk full")
    assert "resume" in line
    entries = results[1].stdout.split()
    assert not [e for e in entries if e.startswith(".tmp-")], entries  # no half-written trajectory
    kept = [e for e in entries if e.startswith("traj_")]
    assert 1 <= len(kept) < 8, entries


def test_a_line_that_does_not_fit_leaves_the_file_as_it_was(tmp_path):
    """``append_json_line`` (records.jsonl, metrics.jsonl) on a disk that fills up mid-line."""
    full = tmp_path / "full"
    full.mkdir()
    probe = (
        "import json, sys\n"
        "from pathlib import Path\n"
        "from navwm_cli.jsonl import append_json_line\n"
        "from navwm_cli.errors import OutputError\n"
        f"path = Path({str(full / 'records.jsonl')!r})\n"
        "append_json_line(path, {'step': 1}, sync=True)\n"
        "before = path.read_bytes()\n"
        f"Path({str(full / 'filler')!r}).write_bytes(b'x' * (60 * 1024 - 100))\n"
        "try:\n"
        "    append_json_line(path, {'step': 2, 'pad': 'y' * 8192}, sync=True)\n"
        "except OutputError as e:\n"
        "    print('ERR', e)\n"
        "print('SAME', path.read_bytes() == before)\n"
    )
    (r,) = in_private_mounts(tmp_path, f"mount -t tmpfs -o size=64k tmpfs {full}", [sys.executable, "-c", probe])
    assert r.returncode == 0, r.stderr
    assert "ERR " + str(full / "records.jsonl") in r.stdout and "disk full" in r.stdout
    assert "SAME True" in r.stdout
