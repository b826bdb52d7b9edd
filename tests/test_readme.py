"""The README's and the guide's command examples against the code: every `navwm` line of their
```bash blocks parses (the command exists, every flag is one of its options, required ones are
given), and the ones that run in seconds on tiny inputs run as written, so docs that drift from
the code fail here."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pytest
import typer
from PIL import Image

from .helpers import navwm

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = (README, ROOT / "docs" / "guide.md")  # the files whose commands are checked

#: Lines not checked, each with why. Everything else that starts with `navwm` is parsed.
EXEMPT = {
    "bash .ci/env navwm demo": "sets up a virtual environment, then a run of minutes; tests/test_cli.py runs demo --quick",
    "bash .ci/env pytest": "the whole test suite",
    "navwm evaluate navigation ... --shard 0/4 --out out/nav": "'...' stands for the flags of the line above",
    "NAVWM_TOKEN=change-me python examples/robot_loop.py --scene apartment-3 --task point":
        "a robot loop against a running server; tests/test_serve.py drives the same client",
}

#: Lines that run as written (in a folder holding their small inputs), each in seconds.
RUN = (
    "navwm --help",
    "navwm plugins",
    "navwm plan --checkpoint shipped --image now.png --depth now.npy --goal-image goal.png --out out/plan",
    "navwm plan --checkpoint shipped+policy=shipped:gnm-tiny-apartments --image now.png --depth now.npy "
    "--goal-image goal.png --out out/plan",
    "navwm plan --checkpoint oracle --scene apartment-7 --pose 4.5,2,0 --goal-point 1.0,0.5 --out out/plan",
)


def commands(docs: tuple[Path, ...] = DOCS) -> list[str]:
    """Every command of the ```bash blocks of ``docs``: continuations joined, comments and a trailing & cut."""
    found, block = [], None
    for line in (line for doc in docs for line in doc.read_text(encoding="utf-8").splitlines()):
        if block is None:
            block = [] if line.strip() == "```bash" else None
            continue
        if line.strip() == "```":
            text = re.sub(r"\\\n\s*", " ", "\n".join(block))
            for cmd in text.splitlines():
                cmd = re.sub(r"\s+#.*$", "", cmd).strip().removesuffix("&").strip()
                if cmd:
                    found.append(" ".join(cmd.split()))
            block = None
        else:
            block.append(line)
    return found


class Unparsable(Exception):
    """A README command the CLI refuses while parsing (Click's UsageError: no such command or flag...)."""


def parse(argv: list[str]) -> None:
    """Parse ``navwm ARGV`` with the real Typer app down to its leaf command, as Click does before it
    runs one; a bad command, an unknown flag or a missing required option raises :class:`Unparsable`.
    (Typer carries its own Click, so its classes are matched by what they do and are called.)"""
    from navwm_cli.cli.app import app

    command = typer.main.get_command(app)
    try:
        ctx = command.make_context("navwm", list(argv))
        while hasattr(command, "resolve_command"):  # a group: descend into the subcommand
            rest = [*(getattr(ctx, "_protected_args", None) or getattr(ctx, "protected_args", [])), *ctx.args]
            if not rest:
                break
            name, command, rest = command.resolve_command(ctx, rest)
            ctx = command.make_context(name, rest, parent=ctx)
    except Exception as e:
        if any(c.__name__ == "UsageError" for c in type(e).__mro__):
            raise Unparsable(e.format_message()) from None
        raise


def test_the_readme_has_the_commands_this_test_knows():
    cmds = commands()
    assert len(cmds) > 30  # the guide's command-line block was found
    missing = [c for c in [*EXEMPT, *RUN] if c not in cmds]
    assert not missing, f"README or docs/guide.md no longer has (update tests/test_readme.py): {missing}"
    readme = commands((README,))
    assert "bash .ci/env pytest" in readme and "bash .ci/env navwm demo" in readme  # the two commands


@pytest.mark.parametrize("cmd", [c for c in dict.fromkeys(commands()) if c not in EXEMPT])
def test_every_readme_command_parses(cmd):
    words = shlex.split(cmd)
    while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):  # NAVWM_TOKEN=... navwm serve
        words.pop(0)
    assert words[0] == "navwm", f"a README command that is neither navwm nor in EXEMPT: {cmd}"
    if "--help" in words:
        return  # --help exits while parsing; it runs below
    try:
        parse(words[1:])
    except Unparsable as e:
        pytest.fail(f"README: {cmd}\n  does not parse: {e}")


def test_the_quick_readme_commands_run(tmp_path):
    rng = np.random.default_rng(0)
    Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "now.png")
    Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "goal.png")
    np.save(tmp_path / "now.npy", rng.uniform(0.5, 3.0, (64, 64)).astype(np.float32))
    for cmd in RUN:
        r = navwm(*shlex.split(cmd)[1:], cwd=tmp_path, check=False)
        assert r.returncode == 0, f"README: {cmd}\n{r.stdout[-1500:]}\n{r.stderr[-1500:]}"
    assert (tmp_path / "out/plan/plan.png").is_file()


def test_a_drifted_command_fails_to_parse():
    with pytest.raises(Unparsable, match="--no-such-flag"):
        parse(["plan", "--checkpoint", "shipped", "--no-such-flag", "1"])
    with pytest.raises(Unparsable, match="--method"):
        parse(["evaluate", "navigation", "--out", "x"])  # --method is required
    with pytest.raises(Unparsable, match="no-such-command"):
        parse(["data", "no-such-command"])
    parse(["evaluate", "navigation", "--method", "oracle", "--wm-sample", "--samples", "4"])


def test_the_readme_is_one_screen_with_its_picture_and_headline():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) < 200
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert pictures and all((ROOT / p).is_file() for p in pictures)
    assert "headline methods=" in text  # the generated table (tests/test_evaluate_tables.py checks its figures)
