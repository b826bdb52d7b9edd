"""Training: the loop's resume is exact, DDP ranks stay in sync, the CLI trains, fine-tunes and generates."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from navwm_cli import checkpoint as ckpt
from navwm_cli.checkpoint import CheckpointError
from navwm_cli.config import load_config
from navwm_cli.errors import ConfigError, DataError
from navwm_cli.evaluation.imagine import load_waypoints, parse_velocities
from navwm_cli.training.loop import lr_at, train
from navwm_cli.training.world import WorldModelTask, finetune_setup
from navwm_cli.world.model import WorldModel

from .helpers import TINY, navwm


def sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


@pytest.fixture(scope="module")
def sim_data(tmp_path_factory) -> Path:
    """Two small simulated datasets (apartment-1 and apartment-2) at 32 px."""
    root = tmp_path_factory.mktemp("sim")
    navwm("collect", "--scenes", "1-2", "-n", "4", "-j", "0", "--out", str(root), *sets(TINY))
    return root


def test_lr_schedule():
    cfg = load_config(None, ["train.steps=100", "train.warmup=10", "train.lr=1e-3"]).train
    assert lr_at(0, cfg) == pytest.approx(1e-4) and lr_at(9, cfg) == pytest.approx(1e-3)
    assert lr_at(99, cfg) == pytest.approx(1e-4, rel=0.05)  # cosine ends at lr * min_lr_ratio


def test_resume_continues_the_same_loss_curve(sim_data, tmp_path):
    cfg = load_config(None, [*TINY, "train.steps=6"])
    task = WorldModelTask(cfg, [sim_data / "apartment-1"])
    straight = train(task, tmp_path / "straight", cfg.train)

    def stop_at_4(step, total, logs):
        if step == 4:
            raise KeyboardInterrupt  # a kill right after the step-4 checkpoint

    with pytest.raises(KeyboardInterrupt):
        train(task, tmp_path / "resumed", cfg.train, progress=stop_at_4)
    resumed = train(task, tmp_path / "resumed", cfg.train)
    assert resumed["resumed_from"] == 4 and straight["resumed_from"] == 0
    a = [json.loads(x) for x in (tmp_path / "straight" / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in b] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([x["loss"] for x in a], [x["loss"] for x in b], rtol=1e-5)
    wa = ckpt.load_checkpoint(tmp_path / "straight").weights()
    wb = ckpt.load_checkpoint(tmp_path / "resumed").weights()
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k])
    kept = sorted(p.name for p in (tmp_path / "straight" / "checkpoints").glob("step_*"))
    assert kept == ["step_00000002", "step_00000004", "step_00000006"]  # keep_last = 3


def test_killed_training_resumes(sim_data, tmp_path):
    """SIGKILL a real `navwm pretrain` mid-run; the rerun resumes from its last checkpoint and finishes."""
    run = tmp_path / "run"
    args = ["pretrain", "--data", str(sim_data / "apartment-1"), "--out", str(run), "--steps", "16", *sets(TINY)]
    proc = subprocess.Popen([sys.executable, "-m", "navwm_cli", *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and ckpt.find_checkpoint(run) is None:
        time.sleep(0.1)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = ckpt.load_checkpoint(run).step
    assert 2 <= first < 16
    r = json.loads(navwm(*args, "--json").stdout)
    assert r["resumed_from"] >= first and r["steps"] == 16
    assert ckpt.load_checkpoint(run).step == 16
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 17))  # no gap, no duplicate after the resume


KILL_IN_SECOND_CHECKPOINT = """
import os, signal, sys
from pathlib import Path
from navwm_cli import checkpoint

written = []
real_save_file = checkpoint.save_file

def save_file(tensors, path, *args, **kwargs):
    real_save_file(tensors, path, *args, **kwargs)
    if Path(path).name == "model.safetensors":
        written.append(path)
        if len(written) == 2:  # the second checkpoint, mid-write: model.safetensors is in its temporary directory
            os.kill(os.getpid(), signal.SIGKILL)

checkpoint.save_file = save_file
sys.argv = ["navwm", *ARGS]
from navwm_cli.cli.app import main
main()
"""


def test_killed_while_writing_a_checkpoint_resumes_from_the_one_before(sim_data, tmp_path):
    """SIGKILL `navwm pretrain` inside its second checkpoint's write (model.safetensors written into
    the temporary directory, the rest not): the first checkpoint is intact and still `latest`, the
    half-written one is never taken for a checkpoint, and the rerun resumes from the first, removes
    the leftover and finishes with every step logged once. With keep_last=1, the strictest pruning,
    the kill must not have pruned the old checkpoint before the new one was complete."""
    run = tmp_path / "run"
    args = ["pretrain", "--data", str(sim_data / "apartment-1"), "--out", str(run), "--steps", "6",
            *sets([*TINY, "train.keep_last=1"])]  # checkpoints at steps 2, 4, 6
    killed = subprocess.run([sys.executable, "-c", KILL_IN_SECOND_CHECKPOINT.replace("ARGS", repr(args))],
                            capture_output=True, text=True, timeout=120)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
    root = run / "checkpoints"
    first = root / "step_00000002"
    [leftover] = [p for p in root.iterdir() if p.name.startswith(ckpt.TMP_PREFIX)]
    assert leftover.name.startswith(".tmp-step_00000004.") and sorted(p.name for p in leftover.iterdir()) == ["model.safetensors"]
    assert sorted(p.name for p in root.iterdir() if not p.name.startswith(ckpt.TMP_PREFIX)) == ["latest", "step_00000002"]
    assert (root / "latest").read_text().strip() == "step_00000002"
    assert ckpt.resumable_checkpoints(run) == [first] and ckpt.find_checkpoint(run) == first
    intact = ckpt.load_checkpoint(run)
    assert intact.step == 2 and intact.state()["step"] == 2
    assert intact.weights(ema=False).keys() == intact.weights(ema=True).keys()
    assert [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
    r = navwm(*args, "--json")
    result = json.loads(r.stdout)
    assert result["resumed_from"] == 2 and result["steps"] == 6
    assert sorted(p.name for p in root.iterdir()) == ["latest", "step_00000006"]  # leftover removed, keep_last=1
    assert ckpt.load_checkpoint(run).step == 6
    steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]  # steps 3-4 of the killed run dropped, redone once


def test_pretrain_finetune_generate_cli(sim_data, tmp_path):
    pre, fine = tmp_path / "pre", tmp_path / "fine"
    dry = json.loads(navwm("pretrain", "--data", str(sim_data), "--out", str(pre), "--dry-run", "--json", *sets(TINY)).stdout)
    assert dry["batch"]["future"] == [2, 64, 11, 8, 8] and len(dry["datasets"]) == 2 and dry["parameters"] > 1000
    navwm("pretrain", "--data", str(sim_data / "apartment-1"), "--out", str(pre), "--steps", "3", "--sampling", "random", *sets(TINY))
    r = json.loads(navwm("finetune", "--from", str(pre), "--data", str(sim_data / "apartment-2"), "--out", str(fine),
                         "--steps", "2", "--json", "--set", "train.log_every=1").stdout)
    assert r["steps"] == 2 and r["resumed_from"] == 0
    cfg = json.loads((ckpt.find_checkpoint(fine) / "config.json").read_text())
    assert cfg["model"]["channels"] == [8, 16] and cfg["navwm"]["robot"]["image_size"] == 32
    bad = navwm("finetune", "--from", str(pre), "--data", str(sim_data), "--out", str(tmp_path / "x"), "--model", "cdit-tiny", check=False)
    assert bad.returncode == 1 and "does not match the checkpoint" in bad.stderr and "unet3d-tiny" in bad.stderr
    with pytest.raises(CheckpointError, match="robot.image_size=64 does not match"):
        finetune_setup(pre, None, None, ["robot.image_size=64"])
    with pytest.raises(CheckpointError, match="model.geometric_prior=True does not match"):
        finetune_setup(pre, None, None, ["model.geometric_prior=true"])  # another input: another network
    exp = json.loads(navwm("export", "--checkpoint", str(fine), "--out", str(tmp_path / "exp"), "--json").stdout)
    assert exp["step"] == 2 and sorted(p.name for p in (tmp_path / "exp").iterdir()) == ["MODEL_CARD.md", "config.json",
                                                                                          "model.safetensors"]
    card = (tmp_path / "exp" / "MODEL_CARD.md").read_text()
    assert "# unet3d-tiny (unet3d)" in card and "step 2 of 2" in card and "- data: apartment-2" in card
    # the training machine's absolute dataset paths stay out of the export (the name of one outside the cwd)
    assert str(sim_data) not in card and str(sim_data) not in (tmp_path / "exp" / "config.json").read_text()
    assert "objective shortcut" in card and "float16" in card
    (tmp_path / "exp" / "README.md").write_text("the model card")  # a folder with more than navwm wrote
    refused = navwm("export", "--checkpoint", str(fine), "--out", str(tmp_path / "exp"), check=False)
    assert refused.returncode == 1 and "not empty" in refused.stderr and "--force" in refused.stderr
    navwm("export", "--checkpoint", str(fine), "--out", str(tmp_path / "exp"), "--force")
    assert sorted(p.name for p in (tmp_path / "exp").iterdir()) == ["MODEL_CARD.md", "README.md", "config.json",
                                                                    "model.safetensors"]
    assert (tmp_path / "exp" / "README.md").read_text() == "the model card"  # kept as it was
    full, slim = WorldModel.from_checkpoint(fine), WorldModel.from_checkpoint(tmp_path / "exp")
    for (k, a), (_, b) in zip(full.model.state_dict().items(), slim.model.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, atol=2e-3, rtol=2e-3, msg=k)  # fp16-rounded EMA weights
    traj = sim_data / "apartment-2" / "traj_00000"
    g = json.loads(navwm("generate", "--checkpoint", str(tmp_path / "exp"), "--trajectory", str(traj), "--start", "2", "--out", str(tmp_path / "g"), "--mean", "--json").stdout)
    assert g["frames"] == 11 and len(g["psnr"]) == 11 and (tmp_path / "g" / "rollout.gif").exists()
    v = json.loads(navwm("generate", "--checkpoint", str(fine), "--image", str(traj / "0.jpg"), "--velocities", "0.3,0.5",
                         "--out", str(tmp_path / "v"), "--json").stdout)
    assert len(v["actions"]) == 11 and sorted(p.name for p in (tmp_path / "v").glob("pred_*.png"))[-1] == "pred_11.png"


def test_bad_velocities_and_waypoints_are_refused(tmp_path):
    with pytest.raises(DataError, match="'3' is not 'v,w'"):
        parse_velocities("1,2;3", 11, 0.25)
    for bad in ("nan,nan", "inf,0", "0.3,-inf"):
        with pytest.raises(DataError, match="is not finite"):
            parse_velocities(bad, 11, 0.25)
    wp = tmp_path / "wp.json"
    wp.write_text(json.dumps([[0.1 * k, 0.0, 0.0] for k in range(10)] + [[1.0, "NaN", 0.0]]).replace('"NaN"', "NaN"))
    with pytest.raises(DataError, match="row 10 is not finite"):
        load_waypoints(wp, 11)


def test_cdit_trains_and_rolls_out(sim_data, tmp_path):
    over = [*TINY[:1], "model.name=cdit-tiny", "model.overrides={hidden_size: 16, depth: 1, heads: 2}", *TINY[2:], "train.steps=2"]
    cfg = load_config(None, over)
    task = WorldModelTask(cfg, [sim_data / "apartment-1"])
    assert task.autoregressive
    train(task, tmp_path / "cdit", cfg.train)
    wm = WorldModel.from_checkpoint(tmp_path / "cdit")
    ctx = np.zeros((2, 1, 32, 32, 3), np.uint8)
    actions = np.tile(np.array([0.1, 0.0, 1.0, 0.0], np.float32), (2, 11, 1)).cumsum(1)
    out = wm.imagine(ctx, actions)
    assert out["rgb"].shape == (2, 11, 32, 32, 3) and out["depth"].shape == (2, 11, 32, 32)
    assert wm.imagine(ctx, actions, mean=True)["rgb"].shape == (2, 11, 32, 32, 3)  # one pass per frame at t = 0
    # One Euler step of the flow-matching field is the posterior mean (data parameterisation) ...
    mean, flow1 = wm.imagine(ctx, actions, mean=True, seed=1)["rgb"], wm.imagine(ctx, actions, flow=True, seed=1)["rgb"]
    assert np.abs(mean.astype(int) - flow1.astype(int)).max() <= 1
    # ... and at temperature 0 the sampler starts from the noise mean: the seed no longer matters.
    a, b = (wm.imagine(ctx, actions, steps=2, temperature=0.0, seed=s)["rgb"] for s in (1, 2))
    assert np.array_equal(a, b) and not np.array_equal(*(wm.imagine(ctx, actions, steps=2, seed=s)["rgb"] for s in (1, 2)))
    with pytest.raises(ConfigError, match="temperature"):
        wm.imagine(ctx, actions, temperature=2.0)
    # Steps finer than d_min (untrained step sizes) integrate the flow-matching field instead.
    wm.cfg.objective.d_min = 0.5
    assert np.array_equal(wm.imagine(ctx, actions, steps=4, seed=3)["rgb"],
                          wm.imagine(ctx, actions, steps=4, flow=True, seed=3)["rgb"])
    # Distillation teaches the whole horizon in one pass: a one-frame model is neither a student nor a teacher
    with pytest.raises(ConfigError, match="distill_from=.*cdit-tiny learns one future frame"):
        WorldModelTask(load_config(None, [*over, f"objective.distill_from={tmp_path / 'cdit'}"]), [sim_data / "apartment-1"])
    with pytest.raises(ConfigError, match="distill_from=.*is a cdit model"):
        WorldModelTask(load_config(None, [*TINY, f"objective.distill_from={tmp_path / 'cdit'}"]), [sim_data / "apartment-1"])


DDP_MAIN = """
import torch, torch.distributed as dist
from navwm_cli.config import load_config
from navwm_cli.training import loop
from navwm_cli.training.world import WorldModelTask

torch.set_num_threads(1)
cfg = load_config(None, OVERRIDES)
task = WorldModelTask(cfg, [DATA])
seen = []
orig_batch = task.batch
def batch(s, r, w):
    b = orig_batch(s, r, w)
    seen.append((b["future"].shape[0], float(b["future"].sum())))
    return b
task.batch = batch
wrapped = {}
class Spy(torch.nn.parallel.DistributedDataParallel):
    def __init__(self, module, *a, **k):
        super().__init__(module, *a, **k)
        wrapped["model"] = module
torch.nn.parallel.DistributedDataParallel = Spy
res = loop.train(task, RUN, cfg.train)
flat = torch.cat([p.detach().flatten() for p in wrapped["model"].parameters()])
both = [torch.zeros_like(flat) for _ in range(2)]
dist.all_gather(both, flat)
# Each rank writes its own file: two processes printing to one pipe can lose or merge lines under load.
with open(f"{RUN}/result-{dist.get_rank()}.txt", "w") as f:
    f.write(f"RESULT {dist.get_rank()} {seen[0][0]} {seen[0][1]} {float((both[0] - both[1]).abs().max())} {res['steps']}")
dist.barrier()  # both ranks are done before either tears gloo down (a rank leaving early can abort the other)
dist.destroy_process_group()
"""


def test_ddp_two_gloo_ranks_stay_in_sync(sim_data, tmp_path):
    """Two processes under torchrun + gloo: each rank trains its own half of the batch; weights stay identical."""
    main = tmp_path / "ddp_main.py"
    main.write_text(DDP_MAIN.replace("OVERRIDES", repr([*TINY, "train.steps=3", "train.batch_size=4"]))
                    .replace("DATA", repr(str(sim_data / "apartment-1"))).replace("RUN", repr(str(tmp_path / "run"))))
    port = 29500 + os.getpid() % 1000
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(port),
                        str(main)], capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=240)
    written = list((tmp_path / "run").glob("result-*.txt"))
    # Under load, gloo can abort a rank at exit, after destroy_process_group ("terminate called without an
    # active exception", exit code -6: a teardown race in torch, seen once in 2026-12 on 2 busy cores). Both
    # ranks have written their results by then, and those are what this test checks.
    teardown_abort = "terminate called without an active exception" in r.stderr and len(written) == 2
    assert r.returncode == 0 or teardown_abort, r.stderr[-3000:]
    rows = sorted(p.read_text().split()[1:] for p in written)
    assert [row[0] for row in rows] == ["0", "1"]
    assert all(int(row[1]) == 2 for row in rows)  # each rank trains half of the global batch of 4
    assert rows[0][2] != rows[1][2]  # ... on different windows
    assert all(float(row[3]) == 0.0 for row in rows)  # and the weights stay identical
    assert ckpt.load_checkpoint(tmp_path / "run").step == 3


@pytest.mark.parametrize(("name", "parameters"), [("shipped", 261_152),  # the distilled student
                                                  ("shipped:unet3d-cpu-apartments", 1_410_640),
                                                  ("shipped:unet3d-cpu-fast-apartments", 261_152)])
def test_shipped_checkpoint_follows_turns_on_an_unseen_apartment(name, parameters):
    """Each shipped world model, turning in place on a scene it never trained on (apartment-3): for
    each true future, the prediction from its own actions is closer than the one from the opposite
    turn, and both beat copying the current frame (frames 6-11, where the two turns differ most)."""
    from navwm_cli.data.windows import relative_actions
    from navwm_cli.sim.env import make_env

    wm = WorldModel.from_checkpoint(name)
    assert wm.cfg.model.name == "unet3d-cpu" and wm.image_size == 64 and wm.geometric_prior
    assert sum(p.numel() for p in wm.model.parameters()) == parameters
    rng = np.random.default_rng(0)
    with make_env("apartment-3") as env:
        for _ in range(3):
            pose = env.sample_free_pose(rng, clearance=0.6)
            now = env.render_at(pose)
            actions, truths = [], []
            for sign in (1, -1):  # left, then right, 6 degrees a frame
                yaws = pose[2] + sign * np.deg2rad(6) * np.arange(1, 12)
                poses = np.concatenate([pose[None], np.stack([np.full(11, pose[0]), np.full(11, pose[1]), yaws], 1)])
                truths.append(np.stack([env.render_at(p).rgb for p in poses[1:]])[5:].astype(np.float64))
                actions.append(relative_actions(poses, 0, np.arange(1, 12)))
            out = wm.imagine(np.repeat(now.rgb[None, None], 2, 0), np.stack(actions),
                             context_depth=np.repeat(now.depth[None, None], 2, 0), mean=True)
            assert out["rgb"].shape == (2, 11, 64, 64, 3) and out["depth"].shape == (2, 11, 64, 64)
            pred = out["rgb"][:, 5:].astype(np.float64)
            copy = now.rgb.astype(np.float64)
            for k in range(2):
                own, other = ((pred[k] - truths[k]) ** 2).mean(), ((pred[1 - k] - truths[k]) ** 2).mean()
                assert own < other and own < ((copy - truths[k]) ** 2).mean()
    with pytest.raises(ckpt.CheckpointError, match="no shipped checkpoint 'nope'"):
        ckpt.load_checkpoint("shipped:nope")


class _Payload:
    """Unpickling this touches a marker file: what a hostile state.pt would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_resume_state_with_a_pickle_payload_is_refused_and_never_runs(tmp_path):
    model = torch.nn.Linear(2, 2)
    path = ckpt.save_checkpoint(tmp_path / "run", 5, model, None, {"model": {}}, {"optimizer": {}})
    assert ckpt.load_checkpoint(path).state()["step"] == 5  # an honest state loads
    marker = tmp_path / "payload-ran"
    torch.save({"optimizer": _Payload(marker), "step": 5}, path / "state.pt")
    with pytest.raises(CheckpointError, match=r"state\.pt: refused to load"):
        ckpt.load_checkpoint(path).state()
    assert not marker.exists()


class _DivergingTask:
    """A linear model whose loss turns NaN at ``bad_step`` (as a NaN position in the data would)."""

    def __init__(self, bad_step: int) -> None:
        self.bad_step = bad_step

    def build_model(self) -> torch.nn.Module:
        return torch.nn.Linear(3, 1)

    def batch(self, step, rank, world):
        x = torch.ones(4, 3)
        return {"x": x * float("nan") if step + 1 == self.bad_step else x}

    def loss(self, model, teacher, batch, generator):
        return model(batch["x"]).pow(2).mean(), {}

    def checkpoint_config(self):
        return {"model": {}}


def test_a_non_finite_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path):
    from navwm_cli.config import TrainSection
    from navwm_cli.training.loop import TrainingDiverged

    cfg = TrainSection(steps=6, batch_size=4, warmup=1, ckpt_every=2, log_every=1, probe_every=0)
    with pytest.raises(TrainingDiverged, match=r"step 5: the loss is nan; .*step_00000004"):
        train(_DivergingTask(bad_step=5), tmp_path / "run", cfg)
    kept = ckpt.load_checkpoint(tmp_path / "run")
    assert kept.step == 4 and all(torch.isfinite(w).all() for w in kept.weights(ema=False).values())


class _SteadyTask(_DivergingTask):
    def __init__(self, features: int = 3) -> None:
        super().__init__(bad_step=-1)
        self.features = features

    def build_model(self) -> torch.nn.Module:
        return torch.nn.Linear(self.features, 1)

    def batch(self, step, rank, world):
        return {"x": torch.ones(4, self.features)}


def test_damaged_checkpoints_give_one_line_and_resume_falls_back_to_an_intact_one(tmp_path, caplog):
    from navwm_cli.config import TrainSection

    run = tmp_path / "run"
    train(_SteadyTask(), run, TrainSection(steps=4, batch_size=4, warmup=1, ckpt_every=2, log_every=1, probe_every=0))
    newest = run / "checkpoints" / "step_00000004"
    data = (newest / "model.safetensors").read_bytes()
    (newest / "model.safetensors").write_bytes(data[: len(data) // 2])  # truncated, as a full disk leaves it
    with pytest.raises(CheckpointError, match=r"step_00000004/model\.safetensors: cannot be read .*damaged or truncated"):
        ckpt.load_checkpoint(newest).weights(ema=False)
    with caplog.at_level("WARNING"):
        r = train(_SteadyTask(), run, TrainSection(steps=6, batch_size=4, warmup=1, ckpt_every=2, log_every=1, probe_every=0))
    assert r["resumed_from"] == 2 and "skipping a damaged checkpoint" in caplog.text and "step_00000004" in caplog.text
    log = run / "metrics.jsonl"
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [1, 2, 3, 4, 5, 6]
    log.write_text(log.read_text() + '{"step": 7, "lo')  # a torn last line
    caplog.clear()
    with caplog.at_level("WARNING"):
        train(_SteadyTask(), run, TrainSection(steps=7, batch_size=4, warmup=1, ckpt_every=1, log_every=1, probe_every=0))
    assert "dropped 1 unreadable line" in caplog.text
    assert [json.loads(line)["step"] for line in log.read_text().splitlines()] == [1, 2, 3, 4, 5, 6, 7]
    state = run / "checkpoints" / "step_00000006" / "state.pt"
    state.write_bytes(state.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"state\.pt: cannot be read"):
        ckpt.load_checkpoint(state.parent).state()
    # other training settings in the same run directory: refused, naming each
    with pytest.raises(CheckpointError, match=r"cannot resume with other settings: train\.batch_size=8 \(the run has 4\); "
                                              r"train\.lr=0\.001 \(the run has 0\.0003\)"):
        train(_SteadyTask(), run, TrainSection(steps=8, batch_size=8, lr=1e-3, warmup=1, ckpt_every=2, probe_every=0))
    # another model in the same run directory: one line, not "Unexpected key(s) in state_dict"
    with pytest.raises(CheckpointError, match=r"its weights do not fit this model .*another --model"):
        train(_SteadyTask(features=5), run, TrainSection(steps=8, batch_size=4, warmup=1, ckpt_every=2, probe_every=0))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs unshare(1) and tmpfs")
def test_a_full_disk_stops_training_with_one_line_and_no_half_written_checkpoint(tmp_path):
    """A 3 MB tmpfs in a private mount namespace: the first checkpoint (4 MB of weights) cannot fit."""
    run = tmp_path / "full"
    run.mkdir()
    script = textwrap.dedent(f"""
        import torch
        from navwm_cli.config import TrainSection
        from navwm_cli.training.loop import train
        from navwm_cli.errors import NavwmError

        class Big:
            def build_model(self): return torch.nn.Linear(1000, 1000)
            def batch(self, step, rank, world): return {{"x": torch.ones(2, 1000)}}
            def loss(self, model, teacher, batch, gen): return model(batch["x"]).pow(2).mean(), {{}}
            def checkpoint_config(self): return {{"model": {{}}}}

        try:
            train(Big(), {str(run)!r}, TrainSection(steps=2, batch_size=2, warmup=1, ckpt_every=1, probe_every=0))
        except NavwmError as e:
            print("ERROR", e)
    """)
    cmd = f"mount -t tmpfs -o size=3m tmpfs {run} && {sys.executable} -c \"$0\"; ls -A {run}/checkpoints"
    r = subprocess.run(["unshare", "-m", "bash", "-c", cmd, script], capture_output=True, text=True)
    if "mount:" in r.stderr or "unshare failed" in r.stderr:
        pytest.skip(f"no private mount namespace here: {r.stderr.strip()[:200]}")
    lines = r.stdout.strip().splitlines()
    assert lines and lines[0].startswith("ERROR ") and "could not write the checkpoint of step 1" in lines[0], r.stdout + r.stderr
    assert "disk full or read-only" in lines[0]
    assert not [x for x in lines[1:] if x.startswith(".tmp-")]  # nothing half-written left behind


def test_finetune_keeps_what_the_same_weights_can_learn_anew(sim_dataset, tmp_path):
    """--set model.prior_fill / prior_composite reach the fine-tune (they were dropped silently once)."""
    from .helpers import train_tiny

    pre = train_tiny(sim_dataset, tmp_path / "pre", "model.geometric_prior=true")
    cfg, weights = finetune_setup(pre, None, None, ["model.prior_fill=nearest", "model.prior_composite=true"])
    assert cfg.model.prior_fill == "nearest" and cfg.model.prior_composite and cfg.model.geometric_prior
    assert weights
    plain, _ = finetune_setup(pre, None, None, [])
    assert plain.model.prior_fill == "current" and not plain.model.prior_composite


def test_a_student_learns_the_teachers_posterior_mean(sim_dataset, tmp_path):
    """objective.distill_from: the loss gains the squared error to the teacher's one-step mean; a student
    that is its teacher has none of it, and a teacher reading other inputs is refused by name."""
    from .helpers import train_tiny

    teacher = train_tiny(sim_dataset, tmp_path / "teacher", "model.geometric_prior=true")
    cfg = load_config(None, [*TINY, "model.geometric_prior=true", f"objective.distill_from={teacher}",
                             "objective.distill_weight=2.0", "train.steps=2"])
    task = WorldModelTask(cfg, [sim_dataset])
    assert not any(p.requires_grad for p in task.teacher.parameters())
    batch = task.batch(0, 0, 1)
    _, logs = task.loss(task.teacher, None, batch, torch.Generator().manual_seed(0))
    assert logs["distill"] == 0.0  # the teacher against itself
    student = task.build_model()
    loss, logs = task.loss(student, None, batch, torch.Generator().manual_seed(0))
    assert logs["distill"] > 0.0
    plain = WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true"]), [sim_dataset])
    base, plain_logs = plain.loss(student, None, batch, torch.Generator().manual_seed(0))
    assert "distill" not in plain_logs
    assert float(loss.detach()) == pytest.approx(float(base.detach()) + 2.0 * logs["distill"], rel=1e-5)
    loss.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in student.parameters())
    run = train(task, tmp_path / "student", cfg.train)
    rows = [json.loads(x) for x in (tmp_path / "student" / "metrics.jsonl").read_text().splitlines()]
    assert run["resumed_from"] == 0 and all("distill" in r for r in rows if "loss" in r)
    notes: list[str] = []  # a fine-tune of the student learns from its data unless asked to distil again
    assert finetune_setup(tmp_path / "student", None, None, [], notes=notes)[0].objective.distill_from is None
    assert "distilled from" in notes[0]
    again, _ = finetune_setup(tmp_path / "student", None, None, [f"objective.distill_from={teacher}"])
    assert again.objective.distill_from == str(teacher)
    with pytest.raises(ConfigError, match="objective.distill_from=.*model.geometric_prior"):
        WorldModelTask(load_config(None, [*TINY, f"objective.distill_from={teacher}"]), [sim_dataset])
    # distill_noise=independent: the teacher draws its own noise, so even the teacher against itself
    # misses by how much its answer depends on the noise, and the student learns the noise-averaged answer
    own = WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true", f"objective.distill_from={teacher}",
                                            "objective.distill_noise=independent"]), [sim_dataset])
    _, own_logs = own.loss(own.teacher, None, batch, torch.Generator().manual_seed(0))
    assert own_logs["distill"] > 0.0
    with pytest.raises(ConfigError, match="objective.distill_noise"):
        load_config(None, [*TINY, "objective.distill_noise=fresh"])
    # distill_candidates: the distilled samples are driven by candidates drawn as the planner's search draws
    # them, at offsets 1..L, their prior rebuilt for the new actions; the data's own loss keeps its actions
    drive = WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true", f"objective.distill_from={teacher}",
                                              "objective.distill_candidates=1.0"]), [sim_dataset])
    cond = {"context": batch["context"], "actions": batch["actions"], "offsets": batch["offsets"],
            "prior": batch["prior"].channels()}
    drawn = drive._with_candidates(batch, cond, torch.Generator().manual_seed(0))
    B, L = batch["actions"].shape[:2]
    assert not torch.allclose(drawn["actions"], batch["actions"]) and drawn["actions"].shape == batch["actions"].shape
    assert torch.equal(drawn["offsets"], torch.arange(1, L + 1).expand(B, L).to(drawn["offsets"].dtype))
    assert not torch.allclose(drawn["prior"], cond["prior"])
    r = drive.cfg.robot
    steps = torch.diff(torch.cat([torch.zeros(B, 1, 2), drawn["actions"][..., :2]], 1), dim=1).norm(dim=-1)
    assert float(steps.max()) <= r.max_v / r.fps + 1e-4  # within the robot's speed, as the planner's candidates
    assert torch.equal(drive._with_candidates(batch, cond, torch.Generator().manual_seed(0))["actions"], drawn["actions"])
    _, drive_logs = drive.loss(drive.teacher, None, batch, torch.Generator().manual_seed(0))
    assert drive_logs["distill"] == 0.0  # the teacher against itself on the drawn actions too
    # distill_depth_weight: the channels that change with depth alone weigh that much more in the term
    deep = WorldModelTask(load_config(None, [*TINY, "model.geometric_prior=true", f"objective.distill_from={teacher}",
                                             "objective.distill_depth_weight=4.0"]), [sim_dataset])
    size = deep.cfg.robot.image_size
    grey = torch.zeros(1, 3, size, size)
    moved = (deep.codec.encode(grey, torch.full((1, size, size), 1.0)) -
             deep.codec.encode(grey, torch.full((1, size, size), 3.0)))[0].abs().flatten(1).amax(1) > 0  # (C,)
    weights = deep._distill_weights
    assert moved.any() and torch.equal(weights == 4.0, moved) and torch.all(weights[~moved] == 1.0)
    _, deep_logs = deep.loss(deep.teacher, None, batch, torch.Generator().manual_seed(0))
    assert deep_logs["distill"] == 0.0
    with pytest.raises(ConfigError, match="objective.distill_depth_weight"):
        load_config(None, [*TINY, "objective.distill_depth_weight=0"])
    with pytest.raises(ConfigError, match="objective.distill_candidates"):
        load_config(None, [*TINY, "objective.distill_candidates=1.5"])
    with pytest.raises(ConfigError, match="objective.distill_candidates.*data.normalize"):
        load_config(None, [*TINY, "objective.distill_candidates=0.5", "data.normalize=true"])
    with pytest.raises(ConfigError, match="objective.distill_from"):
        load_config(None, [*TINY, f"objective.distill_from={teacher}", "objective.parameterization=velocity"])
