"""The fault suite: SIGKILL navwm's long-running commands at random moments, rerun them, compare.

For each operation, a tiny run of the real CLI is made once uninterrupted (the reference, which
also gives its wall time). Then, ``--kills`` times, the same command is started in a fresh
directory, its whole process group is SIGKILLed at a moment drawn uniformly over the reference's
wall time (seeded by ``--seed``), and the same command is rerun there to completion. Checked:

* ``collect`` (one scene, 2 workers): no process of the killed group survives the kill (the
  workers included), and the finished dataset is byte-identical to the reference, every file
  (the same set of paths, hidden ones included; no file is excluded: none holds a timestamp, and
  ``depth.npz``'s zip headers carry zipfile's fixed 1980 date, not the time of writing).
* ``pretrain`` (on the reference dataset): ``metrics.jsonl`` has every step exactly once, in
  order, with the reference's losses, and the final EMA weights equal the reference's (training
  is a pure function of (seed, step); compared to ``--atol``, 0 = bit for bit).
* ``evaluate navigation`` (``baseline`` and ``oracle`` on a few point-goal episodes): exactly one
  record per (method, episode), each equal to the reference's record (success, steps, path,
  trajectory, SPL, ...) but for its wall-time fields.

Work lost is what the killed run had begun and the rerun had to do again. For pretrain it is
exact: the steps logged after the last complete checkpoint, read from metrics.jsonl and
``latest`` right after the kill. For collect and evaluation it is an upper bound, as neither
says what is in flight: one trajectory per worker alive at the kill (a worker still starting up
counts), capped by the trajectories not yet kept; one episode if the kill came after the run
wrote evaluation.json and before its last record. It prints a markdown table (the per-kill
details on stderr) and exits 1 if any check fails.

    python benchmarks/faults.py [--kills 3] [--seed 0] [--ops collect pretrain evaluate] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TINY = ["robot.image_size=32", "collect.max_steps=30"]
COLLECT_N, COLLECT_WORKERS = 12, 2
TRAIN = [
    "model.overrides={channels: [8, 16], attention_levels: [false, true], heads: 2, norm_groups: 4, cross_attention_dim: 16}",
    "train.batch_size=2", "train.log_every=1", "train.ckpt_every=4", "train.warmup=2", "train.latent_cache=false",
]
TRAIN_STEPS = 64  # long enough that most kills land in training, not in the ~8 s start-up
EVAL_METHODS, EVAL_EPISODES = ("baseline", "oracle"), 3
TIMING_FIELDS = ("seconds", "seconds_per_plan", "model_seconds_per_plan")  # wall time: differs run to run


def sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def navwm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "navwm_cli", *args]


def child_env() -> dict[str, str]:
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
            "PYTHONPATH": f"{ROOT}{os.pathsep}{path}" if path else str(ROOT)}


def run_to_end(cmd: list[str], log: Path) -> tuple[float, str]:
    """Run ``cmd`` to completion; (wall seconds, its output), the output also appended to ``log``."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=child_env())
    seconds = time.perf_counter() - t0
    with open(log, "ab") as f:
        f.write(r.stdout)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}; see {log}")
    return seconds, r.stdout.decode(errors="replace")


def warm_up() -> None:
    """Import what the commands import once, so the reference's wall time is not a cold start's."""
    subprocess.run([sys.executable, "-c", "import torch, mujoco, navwm_cli.cli.app"], env=child_env(), check=True)


# ------------------------------------------------------------------------------------ processes


def _stat(pid: int) -> list[str] | None:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def group_members(pgid: int) -> list[int]:
    """Live (non-zombie) processes in process group ``pgid``."""
    found = []
    for d in Path("/proc").glob("[0-9]*"):
        fields = _stat(int(d.name))
        if fields and int(fields[2]) == pgid and fields[0] != "Z":
            found.append(int(d.name))
    return found


def is_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@dataclass
class Kill:
    at: float  # seconds after the start at which the group was killed
    exited_first: bool  # the run had finished before that moment: nothing was killed
    members: list[int]  # the group's processes at the kill
    workers: list[int]  # ... of them, multiprocessing's spawned workers
    survivors: list[int] = field(default_factory=list)  # members still alive 2 s after the kill


def start_and_kill(cmd: list[str], at: float, log: Path, snapshot: Callable[[Kill], None]) -> Kill:
    """Start ``cmd`` in its own process group, SIGKILL the group ``at`` seconds later.

    ``snapshot(kill)`` runs right after the kill, before anything else touches the directory.
    """
    with open(log, "ab") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=child_env(), start_new_session=True)
    t0 = time.perf_counter()
    try:
        proc.wait(timeout=at)
        kill = Kill(at, True, [], [])
        snapshot(kill)
        return kill
    except subprocess.TimeoutExpired:
        pass
    members = group_members(proc.pid)
    workers = [m for m in members if is_worker(m)]  # read before the kill: a dead process has no cmdline
    os.killpg(proc.pid, signal.SIGKILL)
    kill = Kill(time.perf_counter() - t0, False, members, workers)
    proc.wait()
    snapshot(kill)
    deadline = time.time() + 2
    while time.time() < deadline and group_members(proc.pid):
        time.sleep(0.05)
    kill.survivors = group_members(proc.pid)
    return kill


# ------------------------------------------------------------------------------------ operations


@dataclass
class Trial:
    kill: Kill
    lost: int  # units begun by the killed run and redone by the rerun
    seen: str  # what the killed run had left on disk
    seconds_to_finish: float
    failures: list[str] = field(default_factory=list)


class Operation:
    name = ""
    unit = ""
    bound = ""  # "at most " where the work lost is an upper bound, not a count

    def __init__(self, work: Path, args: argparse.Namespace) -> None:
        self.work, self.args = work, args

    def command(self, out: Path) -> list[str]:
        raise NotImplementedError

    def lost_at_kill(self, out: Path, kill: Kill) -> tuple[int, str]:
        """(units begun and lost, what is on disk) right after ``kill``."""
        raise NotImplementedError

    def compare(self, out: Path, reference: Path, output: str = "") -> list[str]:
        """What is wrong with the rerun's result in ``out`` (``output``: what the rerun printed)."""
        raise NotImplementedError

    def total(self) -> int:
        raise NotImplementedError


class Collect(Operation):
    name, unit, bound = "collect", "trajectories", "at most "

    def command(self, out: Path) -> list[str]:
        return navwm_cmd("collect", "--scene", "apartment-5", "-n", str(COLLECT_N), "-j", str(COLLECT_WORKERS),
                         "--out", str(out), *sets(TINY))

    def total(self) -> int:
        return COLLECT_N

    def lost_at_kill(self, out: Path, kill: Kill) -> tuple[int, str]:
        from navwm_cli.data import format as fmt

        kept = len(fmt.list_trajectories(out)) if out.is_dir() else 0
        partial = len(list(out.glob(".tmp-traj_*"))) if out.is_dir() else 0
        seen = f"{kept} trajectories kept, {partial} half-written, {len(kill.workers)} workers killed"
        return min(len(kill.workers), COLLECT_N - kept), seen

    def compare(self, out: Path, reference: Path, output: str = "") -> list[str]:
        return compare_trees(out, reference)


def _files(root: Path) -> dict[str, Path]:
    return {str(p.relative_to(root)): p for p in sorted(root.rglob("*")) if p.is_file()}


def compare_trees(out: Path, reference: Path) -> list[str]:
    """The same files, byte for byte."""
    a, b = _files(out), _files(reference)
    problems = [f"{name}: only in the killed-and-rerun dataset" for name in sorted(a.keys() - b.keys())]
    problems += [f"{name}: missing after the rerun" for name in sorted(b.keys() - a.keys())]
    for name in sorted(a.keys() & b.keys()):
        if a[name].read_bytes() != b[name].read_bytes():
            problems.append(f"{name}: differs from the reference")
    return problems


class Pretrain(Operation):
    name, unit = "pretrain", "steps"

    def command(self, out: Path) -> list[str]:
        return navwm_cmd("pretrain", "--data", str(self.work / "collect-reference"), "--out", str(out),
                         "--steps", str(TRAIN_STEPS), *sets([*TINY[:1], *TRAIN]))

    def total(self) -> int:
        return TRAIN_STEPS

    def lost_at_kill(self, out: Path, kill: Kill) -> tuple[int, str]:
        from navwm_cli import checkpoint as ckpt

        logged = max((row["step"] for row in _metrics(out / "metrics.jsonl", torn_ok=True)), default=0)
        found = ckpt.resumable_checkpoints(out)
        self.saved = ckpt.load_checkpoint(found[0]).step if found else 0
        partial = len(list((out / ckpt.CKPT_DIR).glob(f"{ckpt.TMP_PREFIX}step_*")))
        seen = (f"step {logged} logged, checkpoint {self.saved or 'none'}"
                + (f", {partial} half-written checkpoint" if partial else ""))
        return logged - self.saved, seen

    def compare(self, out: Path, reference: Path, output: str = "") -> list[str]:
        import torch

        from navwm_cli import checkpoint as ckpt

        problems = []
        said = re.findall(r"resumed\s+from\s+(\d+)", output)
        if said != [str(self.saved)]:
            problems.append(f"the rerun says it resumed from {said or 'nothing'}, the last checkpoint at the kill "
                            f"was step {self.saved}")
        rows, ref_rows = _metrics(out / "metrics.jsonl"), _metrics(reference / "metrics.jsonl")
        steps = [r["step"] for r in rows]
        if steps != list(range(1, TRAIN_STEPS + 1)):
            problems.append(f"metrics.jsonl steps {steps}, expected 1..{TRAIN_STEPS} once each")
        else:
            worst = max(abs(r["loss"] - q["loss"]) for r, q in zip(rows, ref_rows, strict=True))
            if worst > self.args.atol:
                problems.append(f"metrics.jsonl: losses differ from the reference by up to {worst:.3g}")
        run, ref = ckpt.load_checkpoint(out), ckpt.load_checkpoint(reference)
        if run.step != TRAIN_STEPS:
            problems.append(f"the last checkpoint is step {run.step}, not {TRAIN_STEPS}")
        wa, wb = run.weights(ema=True), ref.weights(ema=True)
        if wa.keys() != wb.keys():
            problems.append("the EMA weights have other tensors than the reference's")
        else:
            worst = max(float((wa[k].double() - wb[k].double()).abs().max()) if wa[k].numel() else 0.0 for k in wa)
            exact = all(torch.equal(wa[k], wb[k]) for k in wa)
            if not exact and worst > self.args.atol:
                problems.append(f"the final EMA weights differ from the reference's by up to {worst:.3g}")
        return problems


def _metrics(path: Path, torn_ok: bool = False) -> list[dict[str, Any]]:
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text(errors="replace").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if not torn_ok:
                rows.append({"step": None, "loss": float("nan")})
    return rows


class Evaluate(Operation):
    name, unit, bound = "evaluate navigation", "episodes", "at most "

    def command(self, out: Path) -> list[str]:
        methods = [a for m in EVAL_METHODS for a in ("--method", m)]
        return navwm_cmd("evaluate", "navigation", *methods, "--task", "point", "--episodes", str(EVAL_EPISODES),
                         "--samples", "4", "--elites", "2", "--iterations", "1", "--max-steps", "16",
                         "--max-distance", "2.5", "--gifs", "0", "--out", str(out))

    def total(self) -> int:
        return EVAL_EPISODES * len(EVAL_METHODS)

    def lost_at_kill(self, out: Path, kill: Kill) -> tuple[int, str]:
        records = out / "records.jsonl"
        done = records.read_bytes().count(b"\n") if records.exists() else 0
        started = (out / "evaluation.json").exists()
        seen = f"{done} records" if started else "not started"
        return int(started and done < self.total() and not kill.exited_first), seen

    def compare(self, out: Path, reference: Path, output: str = "") -> list[str]:
        from navwm_cli.evaluation.records import read_records

        def by_pair(path: Path) -> tuple[dict[tuple[str, str], dict[str, Any]], list[tuple[str, str]]]:
            rows = read_records(path)
            keys = [(r["method"], r["episode_id"]) for r in rows]
            return {k: {f: v for f, v in r.items() if f not in TIMING_FIELDS} for k, r in zip(keys, rows, strict=True)}, keys

        got, keys = by_pair(out / "records.jsonl")
        want, _ = by_pair(reference / "records.jsonl")
        problems = []
        doubled = sorted({k for k in keys if keys.count(k) > 1})
        if doubled:
            problems.append(f"records.jsonl: {doubled} recorded more than once")
        if got.keys() != want.keys():
            problems.append(f"records.jsonl: pairs {sorted(got)}, the reference has {sorted(want)}")
        for k in sorted(got.keys() & want.keys()):
            diff = sorted(f for f in got[k].keys() | want[k].keys() if got[k].get(f) != want[k].get(f))
            if diff:
                problems.append(f"record {k}: differs from the reference in {', '.join(diff)}")
        return problems


OPERATIONS = {"collect": Collect, "pretrain": Pretrain, "evaluate": Evaluate}


# ------------------------------------------------------------------------------------ the suite


def trial(op: Operation, k: int, at: float, reference: Path) -> Trial:
    out = op.work / f"{op.name.split()[0]}-kill-{k}"
    shutil.rmtree(out, ignore_errors=True)
    log = op.work / f"{out.name}.log"
    lost: list[tuple[int, str]] = []

    def snapshot(kill: Kill) -> None:
        lost.append(op.lost_at_kill(out, kill))

    kill = start_and_kill(op.command(out), at, log, snapshot)
    failures = [f"processes {kill.survivors} of the killed group still alive 2 s after the kill"] if kill.survivors else []
    seconds, output = run_to_end(op.command(out), log)
    failures += op.compare(out, reference, output)
    return Trial(kill, *lost[0], seconds, failures)


def suite(op: Operation, kills: int, rng: random.Random) -> tuple[float, list[Trial]]:
    reference = op.work / f"{op.name.split()[0]}-reference"
    shutil.rmtree(reference, ignore_errors=True)
    wall, _ = run_to_end(op.command(reference), op.work / f"{reference.name}.log")
    print(f"{op.name}: reference {wall:.1f} s", file=sys.stderr)
    trials = []
    for k in range(kills):
        at = rng.uniform(0, wall)
        t = trial(op, k, at, reference)
        state = "finished before the kill" if t.kill.exited_first else f"killed {len(t.kill.members)} processes"
        print(f"  kill {k}: at {t.kill.at:.1f} s ({state}; {t.seen}); {t.lost} {op.unit} lost; rerun {t.seconds_to_finish:.1f} s; "
              + ("ok" if not t.failures else "FAILED: " + "; ".join(t.failures)), file=sys.stderr)
        trials.append(t)
    return wall, trials


def table(results: list[tuple[Operation, float, list[Trial]]]) -> str:
    lines = ["| operation | kills | survived | work lost | median seconds to finish after the kill |",
             "|---|---|---|---|---|"]
    for op, wall, trials in results:
        landed = sum(not t.kill.exited_first for t in trials)
        kills = f"{len(trials)}" + (f" ({len(trials) - landed} after it had finished)" if landed < len(trials) else "")
        survived = sum(not t.failures for t in trials)
        lost = [t.lost for t in trials]
        cell = f"{op.bound}{sum(lost)} {op.unit} in all ({', '.join(map(str, lost))}; of {op.total()} per run)"
        median = statistics.median(t.seconds_to_finish for t in trials)
        lines.append(f"| {op.name} | {kills} | {survived}/{len(trials)} | {cell} | {median:.1f} (uninterrupted: {wall:.1f}) |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kills", type=int, default=3, help="kills per operation")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    p.add_argument("--ops", nargs="+", choices=list(OPERATIONS), default=list(OPERATIONS))
    p.add_argument("--atol", type=float, default=0.0, help="tolerance of the pretrain comparisons (0: bit for bit)")
    p.add_argument("--work", type=Path, default=None, help="working directory (default: a temporary one, removed)")
    args = p.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="navwm-faults-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    ops = args.ops if "collect" in args.ops or "pretrain" not in args.ops else ["collect", *args.ops]
    results = []
    warm_up()
    try:
        for name in ops:
            op = OPERATIONS[name](work, args)
            if name == "collect" and name not in args.ops:  # pretrain trains on the collect reference
                run_to_end(op.command(work / "collect-reference"), work / "collect-reference.log")
                continue
            results.append((op, *suite(op, args.kills, rng)))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    print(table(results))
    failed = [op.name for op, _, trials in results if any(t.failures for t in trials)]
    if failed:
        print(f"checks failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
