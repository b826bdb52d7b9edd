"""Plugin loading: built-ins, entry points, NAVWM_LOAD_PLUGINS, and failures named by plugin."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from navwm_cli import hookspecs, plugins
from navwm_cli.errors import PluginError

REPO = Path(__file__).resolve().parent.parent


def install_fake(site: Path, dist: str, module: str, body: str, ep_name: str | None = None) -> None:
    """Install a one-module distribution the way ``pip install --target`` lays it out."""
    (site / f"{module}.py").write_text(textwrap.dedent(body))
    info = site / f"{dist.replace('-', '_')}-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text(f"[navwm]\n{ep_name or module} = {module}\n")


@pytest.fixture
def site(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("NAVWM_LOAD_PLUGINS", raising=False)
    return tmp_path


SCORER = """
from navwm_cli import hookimpl

class S:
    scorer_id = "{sid}"
    goal_kind = "image"

@hookimpl
def register_scorers(register):
    register(S)
"""


def test_builtins_register_the_apartment_env():
    reg = plugins.get_registry()
    assert "apartment" in reg.envs
    builtin = next(p for p in reg.plugins if p.builtin)
    assert builtin.ids["envs"] == ["apartment"]
    assert set(builtin.ids["codecs"]) == {"pixel", "sd-vae", "taesd"}
    assert set(builtin.ids["scorers"]) == {"lpips", "latent-l2", "distance", "point", "textimage", "critic", "clearance",
                                           "revisit", "avoid-seen", "contact", "follow"}
    assert builtin.hooks == ["register_codecs", "register_envs", "register_scorers"]


def test_builtins_load_through_their_entry_point(monkeypatch):
    """navwm's own plugin is the ``navwm_builtins`` entry point, loaded like a third party's."""
    import importlib.metadata as md
    import types

    from navwm_cli import hookimpl

    fake = types.ModuleType("fake_navwm_builtins")
    fake.register_envs = hookimpl(lambda register: register("fakehouse", lambda name, **kw: None))
    monkeypatch.setitem(sys.modules, "fake_navwm_builtins", fake)
    monkeypatch.setattr(plugins.md, "entry_points", lambda group: [
        md.EntryPoint("navwm_builtins", "fake_navwm_builtins", group)])
    reg = plugins.get_registry()
    assert "fakehouse" in reg.envs and "apartment" not in reg.envs  # what the entry point named, nothing else
    assert [p.name for p in reg.plugins if p.builtin] == ["navwm_builtins"]


def test_builtins_load_without_package_metadata(monkeypatch):
    """A source tree that was never installed has no entry points: the built-ins are imported directly."""
    monkeypatch.setattr(plugins.md, "entry_points", lambda group: [])
    reg = plugins.get_registry()
    assert "apartment" in reg.envs and "latent-l2" in reg.scorers


def test_entry_point_plugin_is_loaded(site):
    install_fake(site, "navwm-fake", "navwm_fake", SCORER.format(sid="fake"))
    reg = plugins.get_registry()
    assert reg.scorers["fake"].__name__ == "S"
    info = next(p for p in reg.plugins if p.name == "navwm_fake")
    assert (info.distribution, info.version, info.builtin) == ("navwm-fake", "0.3", False)
    assert info.ids == {"scorers": ["fake"]}


def test_load_plugins_env_restricts(site, monkeypatch):
    install_fake(site, "navwm-fake", "navwm_fake", SCORER.format(sid="fake"))
    monkeypatch.setenv("NAVWM_LOAD_PLUGINS", "")
    reg = plugins.get_registry()
    assert "fake" not in reg.scorers and "apartment" in reg.envs  # built-ins always load
    plugins.reset()
    monkeypatch.setenv("NAVWM_LOAD_PLUGINS", "navwm-fake")  # a distribution name works too
    assert "fake" in plugins.get_registry().scorers


def test_duplicate_id_names_both_plugins(site):
    install_fake(site, "navwm-a", "navwm_a", SCORER.format(sid="same"))
    install_fake(site, "navwm-b", "navwm_b", SCORER.format(sid="same"))
    with pytest.raises(PluginError, match=r"scorer id 'same' is registered by both 'navwm_a' and 'navwm_b'"):
        plugins.get_registry()


def test_plugin_raising_at_import_is_named(site):
    install_fake(site, "navwm-broken", "navwm_broken", "raise RuntimeError('boom')\n")
    with pytest.raises(PluginError, match=r"plugin 'navwm_broken' \(distribution navwm-broken 0.3\) failed to import: RuntimeError: boom"):
        plugins.get_registry()


def test_plugin_raising_in_a_hook_is_named(site):
    body = "from navwm_cli import hookimpl\n@hookimpl\ndef register_envs(register):\n    raise ValueError('bad env')\n"
    install_fake(site, "navwm-hooky", "navwm_hooky", body)
    with pytest.raises(PluginError, match=r"plugin 'navwm_hooky' raised in register_envs: ValueError: bad env"):
        plugins.get_registry()


def test_misspelled_hook_is_caught(site):
    body = "from navwm_cli import hookimpl\n@hookimpl\ndef register_scorer(register):\n    pass\n"
    install_fake(site, "navwm-typo", "navwm_typo", body)
    with pytest.raises(PluginError, match="navwm_typo"):
        plugins.get_plugin_manager()


def test_register_without_id_is_an_error(site):
    body = "from navwm_cli import hookimpl\nclass X: pass\n@hookimpl\ndef register_codecs(register):\n    register(X)\n"
    install_fake(site, "navwm-noid", "navwm_noid", body)
    with pytest.raises(PluginError, match="without a string codec_id"):
        plugins.get_registry()


def test_unknown_scene_family_lists_the_known_ones():
    with pytest.raises(PluginError, match=r"unknown scene 'habitat-3'; registered scene families: apartment-<...>"):
        plugins.make_env("habitat-3")


def test_every_hook_is_documented():
    """Meta-test (datasette style): every hookspec has a docstring and appears in docs/plugins.md."""
    doc = (REPO / "docs" / "plugins.md").read_text()
    names = [n for n in dir(hookspecs) if n.startswith("register_")]
    assert set(names) == {"register_scorers", "register_envs", "register_codecs", "register_commands"}
    for name in names:
        assert getattr(hookspecs, name).__doc__, name
        assert f"{name}(" in doc, f"{name} missing from docs/plugins.md"


def test_register_commands_hook_adds_a_command(site):
    body = """
    from navwm_cli import hookimpl

    @hookimpl
    def register_commands(cli):
        @cli.command("hello")
        def hello(name: str = "world"):
            print(f"hello {name}")
    """
    install_fake(site, "navwm-hello", "navwm_hello", body)
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-m", "navwm_cli", "hello", "--name", "you"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "hello you"


def test_example_plugin_installs_and_is_listed(tmp_path):
    """The plugin in examples/ installed by pip, seen by the real `navwm plugins`."""
    target = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(target),
         str(REPO / "examples" / "navwm-example-scorer")],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    env = {"PYTHONPATH": os.pathsep.join([str(target), str(REPO)]), "PATH": "/usr/bin:/bin"}  # this checkout's navwm
    r = subprocess.run([sys.executable, "-m", "navwm_cli", "plugins", "--json"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    rows = {row["name"]: row for row in json.loads(r.stdout)}
    ex = rows["example_scorer"]
    assert ex["distribution"] == "navwm-example-scorer" and ex["version"] == "0.1.0"
    assert ex["ids"] == {"scorers": ["colour-hist"]} and ex["hooks"] == ["register_scorers"]
    assert [o["name"] for o in ex["options"]["colour-hist"]] == ["bins"] and "pool" in {o["name"] for o in rows["navwm_builtins"]["options"]["latent-l2"]}
    assert "pixel" in rows["navwm_builtins"]["ids"]["codecs"]
    assert rows["navwm_builtins"]["builtin"] is True
    # and the scorer itself does its job: the goal costs less than another image
    sys.path.insert(0, str(target))
    try:
        import numpy as np
        from navwm_example_scorer import ColourHistogramScorer

        s = ColourHistogramScorer()
        goal = np.zeros((8, 8, 3), np.uint8)
        from navwm_cli.scoring import Imagination

        frames = np.stack([np.zeros((2, 8, 8, 3), np.uint8), np.full((2, 8, 8, 3), 255, np.uint8)])
        imagination = Imagination(frames, np.zeros((2, 2, 3)), np.zeros(3))
        costs = s.score(imagination, s.encode_goal(goal))
        assert costs.shape == (2,) and costs[0] < costs[1]
    finally:
        sys.path.remove(str(target))
    # and as a third party would use it: it has no reset/observe (it does not subclass GoalScorer),
    # which both the planner and closed-loop evaluation must accept
    from PIL import Image

    Image.fromarray(np.full((64, 64, 3), 90, np.uint8)).save(tmp_path / "goal.png")
    env["MUJOCO_GL"] = os.environ.get("MUJOCO_GL", "egl")
    plan = subprocess.run([sys.executable, "-m", "navwm_cli", "plan", "--checkpoint", "oracle", "--scene", "apartment-7",
                           "--pose", "4.5,2,0", "--goal-image", str(tmp_path / "goal.png"), "--scorer", "colour-hist:bins=4",
                           "--samples", "8", "--iterations", "1", "--out", str(tmp_path / "plan"), "--json"],
                          capture_output=True, text=True, env=env)
    assert plan.returncode == 0, plan.stderr
    assert len(json.loads(plan.stdout)["velocities"]) == 11 and json.loads(plan.stdout)["scorer"] == "colour-hist"
    bad = subprocess.run([sys.executable, "-m", "navwm_cli", "plan", "--checkpoint", "oracle", "--scene", "apartment-7",
                          "--pose", "4.5,2,0", "--goal-image", str(tmp_path / "goal.png"), "--scorer",
                          "colour-hist:bins=abc", "--out", str(tmp_path / "bad")], capture_output=True, text=True, env=env)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr, bad.stderr
    assert bad.stderr.strip().splitlines() == [
        "error: scorer 'colour-hist': option bins=abc is not valid: expected an integer in [1, 256]"], bad.stderr
    nav = subprocess.run([sys.executable, "-m", "navwm_cli", "evaluate", "navigation", "--method", "oracle", "--task", "image",
                          "--image-scorer", "colour-hist:bins=4 + 0.05*revisit", "--scenes", "apartment-7", "--episodes", "1",
                          "--samples", "8", "--iterations", "1", "--max-steps", "8", "--out", str(tmp_path / "nav")],
                         capture_output=True, text=True, env=env)
    assert nav.returncode == 0, nav.stderr
    assert len((tmp_path / "nav" / "records.jsonl").read_text().splitlines()) == 1
