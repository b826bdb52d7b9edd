"""The closed-loop benchmark: SPL by hand, baselines, records that survive kills, shards and the report."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from navwm_cli.errors import ConfigError, DataError
from navwm_cli.evaluation.navigation import NavigationEval, episode_list, parse_method, run_navigation
from navwm_cli.evaluation.records import RecordLog, load_records, parse_shard
from navwm_cli.evaluation.report import LEGEND_PX, PLOT_MIN_PX, build_report
from navwm_cli.metrics.navigation import spl, summarize
from navwm_cli.motion import PlanningError
from navwm_cli.planning.baselines import RandomWalk, StraightToPoint
from navwm_cli.planning.cem import CEMConfig
from navwm_cli.planning.mpc import MPCConfig

# --------------------------------------------------------------------------------- SPL by hand


@pytest.mark.parametrize(("success", "geodesic", "path", "expected"), [
    (True, 2.0, 2.5, 0.8),  # a 25 % detour
    (True, 3.0, 6.0, 0.5),
    (True, 2.0, 2.0, 1.0),  # the shortest path exactly
    (True, 2.0, 1.6, 1.0),  # reached within the success radius before the end: max(p, l) = l
    (False, 2.0, 2.0, 0.0),  # failure scores 0 whatever the path
    (True, 0.0, 0.0, 1.0),  # started on the goal
])
def test_spl_hand_computed(success, geodesic, path, expected):
    assert spl(success, geodesic, path) == pytest.approx(expected)


def test_spl_rejects_negative_lengths():
    with pytest.raises(ValueError, match="non-negative"):
        spl(True, -1.0, 2.0)


def test_summarize_means_and_plan_time_only_over_planned_episodes():
    records = [
        {"success": True, "spl": 0.8, "collisions": 0, "path_length": 2.5, "steps": 20, "plan_steps": 5, "seconds_per_plan": 1.0},
        {"success": False, "spl": 0.0, "collisions": 4, "path_length": 1.5, "steps": 60, "plan_steps": 15, "seconds_per_plan": 3.0},
        {"success": True, "spl": 1.0, "collisions": 0, "path_length": 0.0, "steps": 0, "plan_steps": 0, "seconds_per_plan": 0.0},
    ]
    s = summarize(records)
    assert s["episodes"] == 3
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["spl"] == pytest.approx(0.6)
    assert s["collisions"] == pytest.approx(4 / 3)
    assert s["seconds_per_plan"] == pytest.approx(2.0)  # the start-on-goal episode planned nothing


# --------------------------------------------------------------------------------- baselines


def test_straight_baseline_drives_at_a_goal_ahead_and_turns_to_one_behind():
    b = StraightToPoint(max_v=0.5, max_w=1.0, dt=0.25)
    ahead = b.plan(None, None, np.array([3.0, 0.0]))
    assert np.allclose(ahead.velocities[:, 0], 0.5) and np.allclose(ahead.velocities[:, 1], 0.0)
    behind = b.plan(None, None, np.array([-2.0, 0.1]))
    assert behind.velocities[0, 0] == 0.0 and behind.velocities[0, 1] == pytest.approx(1.0)  # turn left first
    near = b.plan(None, None, np.array([0.05, 0.0]))
    assert near.velocities[0, 0] == pytest.approx(0.2)  # does not overshoot a goal 5 cm ahead
    with pytest.raises(PlanningError, match="goal point"):
        b.plan(None, None, "go to the sofa")


def test_random_walk_is_seeded():
    b = RandomWalk(max_v=0.5, max_w=1.0, dt=0.25)
    a, a2, c = b.plan(None, None, None, seed=3), b.plan(None, None, None, seed=3), b.plan(None, None, None, seed=4)
    assert np.array_equal(a.velocities, a2.velocities) and not np.array_equal(a.velocities, c.velocities)
    assert 0.15 <= a.velocities[0, 0] <= 0.5 and abs(a.velocities[0, 1]) <= 1.0


# --------------------------------------------------------------------------------- inputs


def test_shard_defaults_to_torchrun_rank(monkeypatch):
    monkeypatch.delenv("RANK", raising=False)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert parse_shard(None) == (0, 1)
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "3")
    assert parse_shard(None) == (1, 3)


def test_parse_method_and_shard():
    assert parse_method("oracle").kind == "oracle"
    assert parse_method("runs/apt7/").name == "apt7"
    m = parse_method("tiny=shipped")
    assert (m.name, m.kind, m.checkpoint) == ("tiny", "world-model", "shipped")
    with pytest.raises(ConfigError, match="reserved"):
        parse_method("oracle=runs/x")
    assert (parse_method("warp").kind, parse_method("copy").kind) == ("warp", "copy")
    m = parse_method("blind=runs/x")
    assert (m.name, m.kind, m.checkpoint) == ("blind", "blind", "runs/x")
    m = parse_method("b2=blind:shipped")
    assert (m.name, m.kind, m.checkpoint, m.learned) == ("b2", "blind", "shipped", True)
    m = parse_method("blind=blind:shipped")  # the kind said twice: the same as blind=shipped
    assert (m.name, m.kind, m.checkpoint) == ("blind", "blind", "shipped")
    for reserved in ("warp=runs/x", "copy=runs/x"):
        with pytest.raises(ConfigError, match="reserved"):
            parse_method(reserved)
    with pytest.raises(ConfigError, match="no checkpoint after blind"):
        parse_method("b=blind:")
    assert parse_shard("1/3") == (1, 3)
    for bad in ("3/3", "a/b", "1"):
        with pytest.raises(ConfigError, match="--shard"):
            parse_shard(bad)
    with pytest.raises(ConfigError, match="unique"):
        NavigationEval(methods=[parse_method("a=x"), parse_method("a=y")])
    with pytest.raises(ConfigError, match="--task"):
        NavigationEval(methods=[parse_method("oracle")], tasks=["fly"])


def test_a_method_row_may_carry_its_own_cem_initialisation():
    m = parse_method("wm-random=shipped,init=random")
    assert (m.name, m.kind, m.checkpoint, m.init) == ("wm-random", "world-model", "shipped", "random")
    assert parse_method("o2=oracle,init=anchor").planner_init("random") == "anchor"
    assert parse_method("b2=blind:runs/x,init=random").kind == "blind"
    assert parse_method("tiny=shipped").planner_init("random") == "random"  # none of its own: the evaluation's
    with pytest.raises(ConfigError, match="init='grid', expected anchor or random"):
        parse_method("wm=shipped,init=grid")
    with pytest.raises(ConfigError, match="do not plan with CEM"):
        parse_method("baseline,init=random")


def test_a_method_row_may_carry_its_own_search():
    from navwm_cli.planning.defaults import cem_config, parse_search

    m = parse_method("wm-32x3=shipped,cem=32x3:5")
    assert (m.name, m.checkpoint, m.search, m.init) == ("wm-32x3", "shipped", "32x3:5", None)
    c = m.planner(cem_config(), "anchor")
    assert (c.samples, c.iterations, c.elites, c.init) == (32, 3, 5, "anchor")
    both = parse_method("x=shipped+policy=shipped:gnm-tiny-apartments,cem=24x2,init=random")
    assert (both.propose, both.search, both.init) == ("shipped:gnm-tiny-apartments", "24x2", "random")
    c = both.planner(cem_config(), "anchor")
    assert (c.samples, c.iterations, c.elites, c.init) == (24, 2, 4, "random")  # elites: the planning rule
    assert parse_method("tiny=shipped").planner(cem_config(), "anchor") == cem_config()  # none: the evaluation's
    assert parse_search("16x2:4") == (16, 2, 4) and parse_search(" 8x1 ") == (8, 1, None)
    for bad in ("32", "0x3", "4x2:5", "axb", "16x2:"):
        with pytest.raises(ConfigError, match="expected SAMPLESxITERATIONS"):
            parse_method(f"wm=shipped,cem={bad}")
    with pytest.raises(ConfigError, match="do not plan with CEM, so take no cem="):
        parse_method("policy=shipped:gnm-tiny-apartments,cem=32x3")


def test_a_method_row_may_carry_its_own_image_scorer(tmp_path):
    spec = "latent-l2:pool=8 + 0.4*clearance + contact"
    m = parse_method(f"o2=oracle,cem=4x1,image-scorer={spec}")  # the scorer last: the rest of the text is its spec
    assert (m.name, m.search, m.image_scorer) == ("o2", "4x1", spec)
    assert parse_method("o3=oracle,image-scorer=lpips:net=alex,spatial=false").image_scorer == "lpips:net=alex,spatial=false"
    with pytest.raises(ConfigError, match="image-scorer"):
        parse_method("o2=oracle,image-scorer=latent-l2 + ")
    with pytest.raises(ConfigError, match="baseline rows do not plan"):
        parse_method("baseline,image-scorer=latent-l2")
    methods = [parse_method("oracle"), parse_method("o2=oracle,image-scorer=latent-l2:pool=4")]
    cfg = small_eval(methods=methods, tasks=["image", "point"], episodes=1, gifs=0)
    run_navigation(cfg, tmp_path)
    got = {(r["method"], r["task"]): r["scorer"] for r in load_records(tmp_path)}
    assert got[("o2", "image")] == "latent-l2:pool=4" and got[("oracle", "image")] == cfg.scorers["image"]
    assert got[("o2", "point")] == got[("oracle", "point")] == cfg.scorers["point"]  # other goals: the evaluation's


def test_init_rows_plan_with_their_own_initialisation_and_say_so(tmp_path):
    methods = [parse_method("oracle"), parse_method("oracle-random=oracle,init=random"),
               parse_method("oracle-4x1=oracle,cem=4x1")]
    cfg = small_eval(methods=methods, episodes=1, gifs=0)
    run_navigation(cfg, tmp_path)
    by = {r["method"]: r for r in load_records(tmp_path)}
    assert by["oracle-4x1"]["search"] == "4x1:4"  # its own search, elites by the planning section's rule
    assert (by["oracle"]["init"], by["oracle-random"]["init"]) == ("anchor", "random")
    c = cfg.cem
    assert by["oracle"]["search"] == by["oracle-random"]["search"] == f"{c.samples}x{c.iterations}:{c.elites}"
    assert by["oracle"]["trajectory"] != by["oracle-random"]["trajectory"]
    described = json.loads((tmp_path / "evaluation.json").read_text())
    assert [m.get("init") for m in described["methods"]] == [None, "random", None]  # none: described as before
    assert [m.get("search") for m in described["methods"]] == [None, None, "4x1"]
    with pytest.raises(ConfigError, match="--method oracle-random"):  # resuming with the other arm is refused
        run_navigation(small_eval(methods=[parse_method("oracle-random=oracle,init=anchor")], episodes=1, gifs=0),
                       tmp_path)


def test_record_log_cuts_a_half_written_line(tmp_path):
    path = tmp_path / "records.jsonl"
    good = {"method": "oracle", "episode_id": "e0", "task": "point", "success": True}
    path.write_text(json.dumps(good) + "\n" + '{"method": "oracle", "episode_id": "e1", "ta')
    log = RecordLog(path)
    assert log.done() == {("oracle", "e0")}
    log.append({**good, "episode_id": "e1"})
    assert [r["episode_id"] for r in load_records(tmp_path)] == ["e0", "e1"]
    path.write_text("not json\n")
    with pytest.raises(DataError, match="records.jsonl:1"):
        RecordLog(path)


# --------------------------------------------------------------------------------- end to end


def small_eval(**kw) -> NavigationEval:
    base = dict(methods=[parse_method("oracle"), parse_method("baseline")], tasks=["point"], episodes=2,
                cem=CEMConfig(samples=8, elites=2, iterations=2), mpc=MPCConfig(execute_steps=4, max_steps=12),
                max_distance=2.5, gifs=1)
    return NavigationEval(**{**base, **kw})


def test_run_records_every_pair_once_and_reports(tmp_path):
    cfg = small_eval()
    run_navigation(cfg, tmp_path)
    records = load_records(tmp_path)
    assert sorted((r["method"], r["episode_id"]) for r in records) == sorted(
        (m.name, e.episode_id) for e in episode_list(cfg) for m in cfg.methods)
    for r in records:
        assert r["spl"] == pytest.approx(spl(r["success"], r["geodesic_distance"], r["path_length"]))
        assert len(r["trajectory"]) == r["steps"] + 1
    before = (tmp_path / "records.jsonl").read_text()
    run_navigation(cfg, tmp_path)  # everything is done: nothing is redone or appended
    assert (tmp_path / "records.jsonl").read_text() == before
    report = build_report(tmp_path)
    assert report["methods"] == ["oracle", "baseline"]
    md = (tmp_path / "report.md").read_text()
    assert "| oracle |" in md and "| baseline |" in md and "point SPL" in md
    plots = sorted((tmp_path / "plots").glob("*.png"))
    assert len(plots) == 2
    with Image.open(plots[0]) as plot:  # the map at least 600 px, the legend in a panel of its own beside it
        assert max(plot.width - LEGEND_PX, plot.height) >= PLOT_MIN_PX >= 600
        legend = np.asarray(plot.convert("RGB"))[:, -LEGEND_PX + 5:]
        assert (legend == 255).all(axis=-1).mean() > 0.8 and not (legend == 255).all()  # white, with text
    assert list((tmp_path / "gifs" / "oracle").glob("*.gif"))  # baselines imagine nothing: no GIF
    # resuming into the same --out: other planner settings are refused, a subset of methods is fine
    with pytest.raises(ConfigError, match=r"other settings: cem .*iterations': 2.*iterations': 3.*another --out"):
        run_navigation(small_eval(cem=CEMConfig(samples=8, elites=2, iterations=3)), tmp_path)
    with pytest.raises(ConfigError, match=r"the point scorer \('point:felt=true' there, 'point:memory=false' now\)"):
        run_navigation(small_eval(scorers={"point": "point:memory=false"}), tmp_path)
    run_navigation(small_eval(methods=[parse_method("baseline")]), tmp_path)
    described = json.loads((tmp_path / "evaluation.json").read_text())
    assert [m["name"] for m in described["methods"]] == ["oracle", "baseline"]
    assert (tmp_path / "records.jsonl").read_text() == before


def test_a_plain_shipped_row_is_described_by_the_model_it_names(tmp_path):
    """`shipped` names another model after a default changes: an --out begun when it named the old one is not
    extended with the new one's episodes, while the same spec resumes its own run."""
    from navwm_cli.checkpoint import SHIPPED_DEFAULT
    from navwm_cli.evaluation.navigation import _resume_description

    cfg = small_eval(methods=[parse_method("wm=shipped"), parse_method("blind=shipped")])
    described = _resume_description(tmp_path, cfg)
    assert [m["checkpoint"] for m in described["methods"]] == [f"shipped:{SHIPPED_DEFAULT}"] * 2
    (tmp_path / "evaluation.json").write_text(json.dumps(described))
    (tmp_path / "records.jsonl").write_text('{"method": "wm"}\n')
    assert _resume_description(tmp_path, cfg)["methods"] == described["methods"]  # the same run resumes
    old = {**described, "methods": [{"name": "wm", "kind": "world-model", "checkpoint": "shipped"}]}
    (tmp_path / "evaluation.json").write_text(json.dumps(old))  # written when `shipped` named another model
    with pytest.raises(ConfigError, match=r"other settings: --method wm .*'shipped'.*"
                                          f"'shipped:{SHIPPED_DEFAULT}'"):
        _resume_description(tmp_path, cfg)


def test_shards_split_the_episodes_and_merge_to_the_whole(tmp_path):
    cfg = small_eval(methods=[parse_method("baseline")], tasks=["point", "image", "language"], gifs=0)
    for i in range(2):
        run_navigation(cfg, tmp_path, shard=(i, 2))
    files = sorted(p.name for p in tmp_path.glob("records*.jsonl"))
    assert files == ["records-0of2.jsonl", "records-1of2.jsonl"]
    merged = sorted(r["episode_id"] for r in load_records(tmp_path))
    assert merged == sorted(e.episode_id for e in episode_list(cfg))
    summary = build_report(tmp_path, plots=False)["summary"]["baseline"]
    assert summary["point"]["episodes"] == summary["language"]["episodes"] == 2
    # Separate evaluations (e.g. one per scene) merge into one report elsewhere.
    other = tmp_path / "other"
    run_navigation(small_eval(methods=[parse_method("baseline")], scenes=["apartment-3"], gifs=0), other)
    merged = build_report(tmp_path / "all", plots=False, sources=[tmp_path, other])
    assert merged["summary"]["baseline"]["point"]["episodes"] == 4 and "apartment-3/point" in merged["summary"]["baseline"]


def test_killed_evaluation_resumes_without_redoing_or_losing_episodes(tmp_path):
    """SIGKILL a real `navwm evaluate navigation` after its first episode; the rerun finishes the rest."""
    out = tmp_path / "eval"
    args = [sys.executable, "-m", "navwm_cli", "evaluate", "navigation", "--method", "oracle", "--task", "point",
            "--episodes", "3", "--samples", "8", "--elites", "2", "--iterations", "2", "--max-steps", "16",
            "--max-distance", "2.5", "--gifs", "0", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    records = out / "records.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (records.exists() and records.read_text().count("\n") >= 1):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = records.read_text().splitlines()
    assert 1 <= len(first) < 3, "the kill should land mid-evaluation"
    r = subprocess.run([*args, "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = records.read_text().splitlines()
    assert lines[: len(first)] == first  # finished episodes kept as they were, not redone
    ids = [json.loads(line)["episode_id"] for line in lines]
    assert len(ids) == 3 and len(set(ids)) == 3
    assert json.loads(r.stdout)["summary"]["oracle"]["point"]["episodes"] == 3


def test_the_controls_drive_the_same_episodes(tmp_path):
    """warp and copy (no weights) and the shipped model's blind control, through the real planner and simulator."""
    cfg = small_eval(methods=[parse_method(m) for m in ("warp", "copy", "blind=shipped")], tasks=["point"],
                     episodes=1, gifs=0, wm_mean=True)
    run_navigation(cfg, tmp_path)
    records = {r["method"]: r for r in load_records(tmp_path)}
    assert set(records) == {"warp", "copy", "blind"}
    assert {r["kind"] for r in records.values()} == {"warp", "copy", "blind"}
    assert len({r["episode_id"] for r in records.values()}) == 1
    for r in records.values():
        assert r["plan_steps"] >= 1 and len(r["trajectory"]) == r["steps"] + 1


def test_missing_weights_fail_before_the_first_episode(tmp_path):
    """A scorer without its weights, or a policy checkpoint that is not there, stops the evaluation
    before any episode runs (here the baseline's would otherwise come first)."""
    from tests.helpers import navwm

    env = {"TORCH_HOME": str(tmp_path / "torch"), "HF_HOME": str(tmp_path / "hf")}
    out = tmp_path / "nav"
    r = navwm("evaluate", "navigation", "--method", "baseline", "--method", "oracle", "--task", "image",
              "--image-scorer", "lpips", "--episodes", "1", "--out", str(out), check=False, env=env)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "lpips" in r.stderr.lower(), r.stderr[-1500:]
    assert not (out / "records.jsonl").exists() or not (out / "records.jsonl").read_text().strip()
    r = navwm("evaluate", "navigation", "--method", "baseline", "--method", f"policy={tmp_path / 'nope'}",
              "--task", "image", "--episodes", "1", "--out", str(out), check=False)
    assert r.returncode == 1 and "nope" in r.stderr and "Traceback" not in r.stderr, r.stderr[-1500:]
    assert not (out / "records.jsonl").exists() or not (out / "records.jsonl").read_text().strip()


# ------------------------------------------------------------------------- report statistics


def _outcome_records(outcomes: list[tuple[bool, bool]], **extra) -> list[dict]:
    """Records of a world model ``wm`` and the ``warp`` on the same episodes, one (wm, warp) outcome each."""
    records = []
    for i, pair in enumerate(outcomes):
        for (name, kind), success in zip([("wm", "world-model"), ("warp", "warp")], pair, strict=True):
            records.append({"method": name, "kind": kind, "scene": "apartment-5", "seed": 0, "task": "image",
                            "episode_id": f"apartment-5-image-0-{i:04d}", "success": success, "spl": 0.8 * success,
                            "collisions": 0, "path_length": 3.0, "steps": 20, "plan_steps": 5,
                            "seconds_per_plan": 1.0, **extra})
    return records


def test_report_pairs_methods_with_intervals_through_the_cli(tmp_path):
    """6 wins / 8 losses of the warp against the world model (and 6 both, 10 neither): the exact
    McNemar p is 0.79, the world model's SR 14/30 has the Wilson interval [0.30, 0.64]."""
    from navwm_cli.evaluation.records import write_compressed
    from tests.helpers import navwm

    outcomes = [(False, True)] * 6 + [(True, False)] * 8 + [(True, True)] * 6 + [(False, False)] * 10
    shipped = write_compressed(_outcome_records(outcomes), tmp_path / "results" / "image.jsonl.gz")
    r = navwm("evaluate", "report", str(shipped), "--out", str(tmp_path / "rep"), "--no-plots", "--json")
    report = json.loads(r.stdout)
    assert report["reference"] == "wm"  # the world-model row by default
    p = report["paired"]["warp"]["image"]
    assert (p["episodes"], p["wins"], p["losses"], p["both"], p["neither"]) == (30, 6, 8, 6, 10)
    assert p["p_value"] == pytest.approx(0.7905, abs=1e-4) and p["sr_difference"] == pytest.approx(-2 / 30)
    lo, hi = p["sr_difference_interval"]
    assert lo < -2 / 30 < hi and lo < 0 < hi
    s = report["summary"]["wm"]["image"]
    assert s["success_rate"] == pytest.approx(14 / 30)
    assert s["sr_interval"] == pytest.approx([0.3023, 0.6379], abs=1e-3)
    assert s["spl_interval"][0] < s["spl"] < s["spl_interval"][1]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Paired against wm" in md and "| image | warp | 30 | 6 / 8 | -0.07 [" in md and "| 0.79 |" in md
    assert "| wm | 0.47 [0.30, 0.64] |" in md
    # the other way round, with --reference
    r = navwm("evaluate", "report", str(shipped), "--out", str(tmp_path / "rep2"), "--no-plots", "--json",
              "--reference", "warp")
    p = json.loads(r.stdout)["paired"]["wm"]["image"]
    assert (p["wins"], p["losses"]) == (8, 6)
    r = navwm("evaluate", "report", str(shipped), "--out", str(tmp_path / "rep3"), "--reference", "nwm", check=False)
    assert r.returncode == 1 and "--reference 'nwm'" in r.stderr and "Traceback" not in r.stderr
    r = navwm("evaluate", "report", str(shipped), check=False)
    assert r.returncode == 1 and "is a records file" in r.stderr and "--out" in r.stderr


def test_report_refuses_to_mix_protocol_splits(tmp_path):
    from navwm_cli.evaluation.records import write_compressed

    val = write_compressed(_outcome_records([(True, False)], protocol="apartments-v1", split="validation", tier="easy"),
                           tmp_path / "val.jsonl.gz")
    test = write_compressed(_outcome_records([(True, False)], protocol="apartments-v1", split="test", tier="easy"),
                            tmp_path / "test.jsonl.gz")
    with pytest.raises(DataError, match="apartments-v1 validation, apartments-v1 test: report each"):
        build_report(tmp_path / "rep", plots=False, sources=[val, test])
    report = build_report(tmp_path / "rep", plots=False, sources=[val])
    assert report["protocol"] == ["apartments-v1 validation"] and "image-easy" in report["summary"]["wm"]
