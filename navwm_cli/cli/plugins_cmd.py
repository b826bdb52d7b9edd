"""``navwm plugins``: what is loaded."""

from __future__ import annotations

from rich.table import Table

from navwm_cli.cli.options import JsonOpt
from navwm_cli.cli.render import out, print_json


def plugins(json_: JsonOpt = False) -> None:
    """List loaded plugins: name, distribution, version, hooks and the ids they register."""
    from dataclasses import asdict

    from navwm_cli.plugins import get_plugin_manager, get_registry

    pm = get_plugin_manager()
    reg = get_registry()
    rows = []
    for info in reg.plugins:
        hooks = sorted(h.name for h in pm.get_hookcallers(pm.get_plugin(info.name)) or [])
        rows.append({**asdict(info), "hooks": hooks})
    if json_:
        print_json(rows)
        return
    table = Table("plugin", "distribution", "version", "hooks", "ids")
    for r in rows:
        ids = "; ".join(f"{kind}: {', '.join(v)}" for kind, v in r["ids"].items())
        table.add_row(r["name"] + (" (built-in)" if r["builtin"] else ""), r["distribution"], r["version"], ", ".join(r["hooks"]), ids)
    out.print(table)
