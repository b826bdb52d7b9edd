"""DESIGN.md's import rule, checked on every module's imports (top-level and inside functions).

The pipeline runs left to right and each stage imports only stages to its left::

    sim -> data -> codecs -> models + objectives -> world (runtime) -> planning <- scoring
                                  `-> training             evaluation, serve <-'   cli, demo (on top)

Training and the runtime world model are siblings: planning, world, evaluation and serving never
import training. Neutral modules (``errors``, ``config``, ``checkpoint``, ``hub``, ``jsonl``,
``geometry``, ``motion``, ``hookspecs``, ``plugins``) may be imported from anywhere, and no package imports
another's private (``_underscored``) names.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "navwm_cli"

# package -> the packages it must never import
FORBIDDEN = {
    "sim": {"data", "codecs", "models", "objectives", "world", "planning", "scoring", "training", "evaluation",
            "metrics", "serve", "cli"},
    "data": {"codecs", "models", "objectives", "world", "planning", "scoring", "training", "evaluation", "serve",
             "cli"},
    "codecs": {"models", "objectives", "world", "planning", "scoring", "training", "evaluation", "serve", "cli"},
    "models": {"world", "planning", "scoring", "training", "evaluation", "serve", "cli"},
    "objectives": {"world", "planning", "scoring", "training", "evaluation", "serve", "cli"},
    "world": {"planning", "training", "evaluation", "serve", "cli"},
    "scoring": {"planning", "training", "evaluation", "serve", "cli"},
    "planning": {"training", "evaluation", "serve", "cli"},
    "metrics": {"planning", "training", "evaluation", "serve", "cli"},  # scoring: LPIPS network, pixel control
    "training": {"planning", "evaluation", "serve", "cli"},
    "evaluation": {"training", "serve", "cli"},
    "serve": {"training", "cli"},
}
NEUTRAL = {"errors", "config", "checkpoint", "hub", "jsonl", "geometry", "motion", "hookspecs", "plugins"}


def imports() -> list[tuple[str, str, list[str], str]]:
    """(importing package, imported navwm_cli subpackage, names imported, where) for every import."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        here = rel.parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [(a.name, []) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [(node.module, [a.name for a in node.names])]
            else:
                continue
            for module, names in targets:
                parts = module.split(".")
                if parts[0] == "navwm_cli" and len(parts) > 1:
                    out.append((here, parts[1], names, f"navwm_cli/{rel}:{node.lineno} imports {module}"))
    return out


IMPORTS = imports()


def test_the_scan_sees_the_imports():
    assert any(where.startswith("navwm_cli/planning/") for _, _, _, where in IMPORTS)
    assert any(target == "world" for here, target, _, _ in IMPORTS if here == "planning")


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_each_stage_imports_only_stages_to_its_left(package):
    bad = [where for here, target, _, where in IMPORTS if here == package and target in FORBIDDEN[package]]
    assert not bad, "\n".join(bad)


def test_neutral_modules_import_no_stage():
    stages = set(FORBIDDEN) | {"cli", "builtins"}
    bad = [where for here, target, _, where in IMPORTS
           if here in NEUTRAL - {"plugins", "config"} and target in stages]
    assert not bad, "\n".join(bad)
    # config names the robot's defaults (sim) and nothing further right
    assert not [w for here, t, _, w in IMPORTS if here == "config" and t in stages - {"sim"}]


def test_no_package_imports_another_packages_private_names():
    bad = [where + f" ({', '.join(n for n in names if n.startswith('_'))})"
           for here, target, names, where in IMPORTS
           if here != target and any(n.startswith("_") and not n.startswith("__") for n in names)]
    assert not bad, "\n".join(bad)


def test_only_the_cli_imports_the_cli_and_the_demo_pipeline():
    bad = [where for here, target, _, where in IMPORTS
           if target in ("cli", "demo") and here not in ("cli", "__main__", target)]
    assert not bad, "\n".join(bad)
