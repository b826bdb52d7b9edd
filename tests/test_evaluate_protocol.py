"""The benchmark protocol: its splits never touch a training apartment, and one real command runs
a slice of it, sharded and resumable, into records that say which protocol and split they ran."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from navwm_cli.errors import ConfigError
from navwm_cli.evaluation.navigation import episode_list, parse_method
from navwm_cli.evaluation.protocol import APARTMENTS_V1, PROTOCOLS, get_protocol
from tests.helpers import navwm

ASSETS = Path(__file__).resolve().parents[1] / "navwm_cli" / "assets"


def _scene_numbers(text: str) -> set[int]:
    """``10-29``, ``5,6`` or ``7`` -> the apartment numbers."""
    out: set[int] = set()
    for part in text.split(","):
        a, _, b = part.partition("-")
        out |= set(range(int(a), int(b or a) + 1))
    return out


def _trained_apartments() -> set[str]:
    """Every apartment a shipped model names as its training data: the model cards' data lines,
    the READMEs' "apartments (A-B)", and the ``--scenes`` of their training commands (``navwm ...
    train``, ``pretrain``, and ``collect`` into ``data/train``; held-out collections and
    evaluations go elsewhere)."""
    found: set[str] = set()
    for folder in ASSETS.iterdir():
        for name in ("MODEL_CARD.md", "README.md"):
            text = (folder / name).read_text()
            for line in text.splitlines():
                if line.startswith("- data:"):
                    found |= set(re.findall(r"apartment-\d+", line))
                training = re.search(r"navwm (?:\w+ )?(?:train|pretrain)\b", line) or (
                    "navwm collect" in line and "data/train" in line)
                for scenes in re.findall(r"--scenes ([\d,-]+)", line) if training else []:
                    found |= {f"apartment-{k}" for k in _scene_numbers(scenes)}
            for a, b in re.findall(r"apartments\s+\((\d+)-(\d+)\)", text):
                found |= {f"apartment-{k}" for k in range(int(a), int(b) + 1)}
    return found


def test_splits_are_disjoint_from_each_other_and_from_training():
    trained = _trained_apartments()
    assert {f"apartment-{k}" for k in range(10, 30)} <= trained  # the twenty pre-training apartments were found
    for p in PROTOCOLS.values():
        val, test = set(p.validation), set(p.test)
        assert val and test and not val & test
        assert not (val | test) & (trained | set(p.excluded)), (val | test) & (trained | set(p.excluded))
        assert trained <= set(p.excluded)


def test_protocol_settings_and_slices():
    cfg = APARTMENTS_V1.evaluation("test", [parse_method("baseline")])
    assert cfg.scenes == [f"apartment-{k}" for k in range(40, 50)] and cfg.episodes == 5
    assert (cfg.cem.samples, cfg.cem.iterations, cfg.cem.elites, cfg.init) == (16, 2, 4, "anchor")
    assert [t.name for t in cfg.tiers] == ["easy", "hard"] and cfg.wm_mean and cfg.protocol == "apartments-v1"
    assert cfg.split == "test"
    with pytest.raises(ConfigError, match="--split 'train': expected validation or test"):
        APARTMENTS_V1.evaluation("train", [parse_method("baseline")])
    with pytest.raises(ConfigError, match="--protocol 'apartments-v0': expected one of apartments-v1"):
        get_protocol("apartments-v0")
    # a slice is a prefix of the full lists: the same episodes, fewer of them
    small = APARTMENTS_V1.evaluation("validation", [parse_method("baseline")], tasks=["point"], tiers=["hard"],
                                     scenes=["apartment-5"], episodes=2)
    full = APARTMENTS_V1.evaluation("validation", [parse_method("baseline")], tasks=["point"], tiers=["hard"],
                                    scenes=["apartment-5"])
    assert episode_list(small) == episode_list(full)[:2]
    assert all(e.tier == "hard" and 4 <= e.geodesic_distance <= 8 for e in episode_list(full))
    # validation may draw more of the same lists for a choice (its first episodes are the protocol's); test may not
    more = APARTMENTS_V1.evaluation("validation", [parse_method("baseline")], tasks=["point"], tiers=["hard"],
                                    scenes=["apartment-5"], episodes=5)
    assert len(episode_list(more)) == 5 and episode_list(more)[:3] == episode_list(full)
    with pytest.raises(ConfigError, match="--episodes 6: apartments-v1 takes 1 to 5, its count per scene, task and tier on test"):
        APARTMENTS_V1.evaluation("test", [parse_method("baseline")], episodes=6)
    with pytest.raises(ConfigError, match="--episodes 0: apartments-v1 takes at least 1"):
        APARTMENTS_V1.evaluation("validation", [parse_method("baseline")], episodes=0)


def test_one_command_runs_a_protocol_slice_sharded(tmp_path):
    out = tmp_path / "v1"
    args = ["evaluate", "navigation", "--protocol", "apartments-v1", "--split", "validation", "--task", "point",
            "--tier", "hard", "--tier", "easy", "--scenes", "apartment-5", "--episodes", "1", "--method", "baseline",
            "--out", str(out), "--json"]
    for i in range(2):
        navwm(*args, "--shard", f"{i}/2")
    records = [json.loads(line) for f in sorted(out.glob("records-*of2.jsonl")) for line in f.read_text().splitlines()]
    assert sorted(r["episode_id"] for r in records) == ["apartment-5-point-0-0000", "apartment-5-point-hard-0-0000"]
    for r in records:
        assert (r["protocol"], r["split"]) == ("apartments-v1", "validation")
        assert r["tier"] == ("hard" if "hard" in r["episode_id"] else "easy")
    hard = next(r for r in records if r["tier"] == "hard")
    assert not hard["success"] and hard["collisions"] >= 1  # driving straight at a hard goal meets the obstacle
    described = json.loads((out / "evaluation.json").read_text())
    assert described["protocol"] == "apartments-v1" and {t["name"] for t in described["tiers"]} == {"easy", "hard"}
    report = json.loads(navwm("evaluate", "report", str(out), "--no-plots", "--json").stdout)
    assert report["protocol"] == ["apartments-v1 validation"]
    assert set(report["summary"]["baseline"]) >= {"point-easy", "point-hard"}
    # the same --out with the other split, or a setting the protocol fixes, is one clear error
    r = navwm(*[a if a != "validation" else "test" for a in args if a not in ("--scenes", "apartment-5")],
              check=False)
    assert r.returncode == 1 and "split (validation there, test now)" in r.stderr and "Traceback" not in r.stderr
    r = navwm(*args, "--samples", "8", "--max-steps", "10", check=False)
    assert r.returncode == 1 and "--samples, --max-steps: fixed by --protocol apartments-v1" in r.stderr
    r = navwm("evaluate", "navigation", "--method", "baseline", "--tier", "hard", "--out", str(tmp_path / "x"),
              check=False)
    assert r.returncode == 1 and "--tier needs --protocol" in r.stderr
    r = navwm("evaluate", "navigation", "--method", "baseline", "--split", "test", "--out", str(tmp_path / "x"),
              check=False)
    assert r.returncode == 1 and "--split needs --protocol" in r.stderr
