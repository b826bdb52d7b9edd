"""Plugin discovery and the registries built from it.

Built-in parts (the apartment simulator, the codecs, the scorers and terms) use
the same hooks and the same mechanism as third-party plugins: navwm's own
``navwm`` entry point ``navwm_builtins = "navwm_cli.builtins"`` (pyproject.toml)
is loaded like any other. Only where navwm's package metadata is missing (the
package imported from a source tree that was never installed) is
``navwm_cli.builtins`` imported directly instead, so that navwm still works.
Third-party plugins are the other ``navwm`` entry points of installed
distributions, loaded on first use. ``NAVWM_LOAD_PLUGINS`` restricts which: a
comma-separated list of entry-point or distribution names; the empty string
loads none (the escape hatch for a broken plugin). Built-ins always load.
"""

from __future__ import annotations

import importlib
import importlib.metadata as md
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import pluggy

from navwm_cli import hookspecs
from navwm_cli.errors import ConfigError, PluginError

log = logging.getLogger(__name__)

GROUP = "navwm"
BUILTIN_MODULES = {"navwm_builtins": "navwm_cli.builtins"}  # plugin name -> module
REGISTER_HOOKS = ("register_scorers", "register_envs", "register_codecs")


@dataclass
class PluginInfo:
    name: str  # entry-point name, or the module name of a built-in
    distribution: str  # the distribution that provides it
    version: str
    builtin: bool
    hooks: list[str] = field(default_factory=list)
    ids: dict[str, list[str]] = field(default_factory=dict)  # hook -> registered ids


@dataclass
class Registry:
    """Everything the loaded plugins registered, by kind and id."""

    scorers: dict[str, type] = field(default_factory=dict)
    envs: dict[str, Callable[..., Any]] = field(default_factory=dict)
    codecs: dict[str, type] = field(default_factory=dict)
    owners: dict[tuple[str, str], str] = field(default_factory=dict)  # (kind, id) -> plugin name
    plugins: list[PluginInfo] = field(default_factory=list)


_pm: pluggy.PluginManager | None = None
_registry: Registry | None = None
_infos: list[PluginInfo] = []


def _allowed() -> set[str] | None:
    raw = os.environ.get("NAVWM_LOAD_PLUGINS")
    if raw is None:
        return None
    return {part.strip() for part in raw.split(",") if part.strip()}


def _dist_of(ep: md.EntryPoint) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "?", "?"
    return dist.metadata["Name"], dist.version


def _load_into(pm: pluggy.PluginManager) -> list[PluginInfo]:
    infos: list[PluginInfo] = []
    entry_points = list(md.entry_points(group=GROUP))
    own_version = md.version("navwm") if _installed() else "dev"
    for name, mod_name in BUILTIN_MODULES.items():
        ep = next((e for e in entry_points if e.name == name), None)
        if ep is not None:
            module = _load_entry_point(ep, *_dist_of(ep))
        else:  # no package metadata (a source tree that was never installed): the module itself
            log.debug("no %r entry point in group %r; importing %s directly", name, GROUP, mod_name)
            module = importlib.import_module(mod_name)
        pm.register(module, name=name)
        infos.append(PluginInfo(name, "navwm", own_version, True))
    allowed = _allowed()
    for ep in entry_points:
        dist_name, version = _dist_of(ep)
        if ep.name in BUILTIN_MODULES:
            continue  # ours: registered above
        if allowed is not None and ep.name not in allowed and dist_name not in allowed:
            log.debug("skipping plugin %s (NAVWM_LOAD_PLUGINS)", ep.name)
            continue
        if pm.get_plugin(ep.name) is not None:
            raise PluginError(f"two plugins are named {ep.name!r} (one from distribution {dist_name!r})")
        pm.register(_load_entry_point(ep, dist_name, version), name=ep.name)
        infos.append(PluginInfo(ep.name, dist_name, version, False))
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        raise PluginError(f"plugin {exc.plugin!r} implements a hook navwm does not have: {exc}") from None
    return infos


def _load_entry_point(ep: md.EntryPoint, dist_name: str, version: str) -> Any:
    try:
        return ep.load()
    except Exception as exc:  # a plugin's import can fail in any way
        raise PluginError(
            f"plugin {ep.name!r} (distribution {dist_name} {version}) failed to import: "
            f"{exc.__class__.__name__}: {exc}. Set NAVWM_LOAD_PLUGINS='' to start without it."
        ) from exc


def _installed() -> bool:
    try:
        md.version("navwm")
    except md.PackageNotFoundError:
        return False
    return True


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, loading plugins on first call."""
    global _pm, _infos
    if _pm is None:
        pm = pluggy.PluginManager(GROUP)
        pm.add_hookspecs(hookspecs)
        _infos = _load_into(pm)
        _pm = pm
    return _pm


def _collect(pm: pluggy.PluginManager, infos: list[PluginInfo]) -> Registry:
    reg = Registry(plugins=infos)
    by_name = {info.name: info for info in infos}
    for info in infos:
        plugin = pm.get_plugin(info.name)
        info.hooks = sorted(
            h.name for h in pm.get_hookcallers(plugin) or [] if h.name.startswith("register_")
        )
    for hook_name in REGISTER_HOOKS:
        kind = hook_name.removeprefix("register_")
        table: dict[str, Any] = getattr(reg, kind)
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            owner = impl.plugin_name

            def register(*args: Any, _kind: str = kind, _owner: str = owner, _table: dict = table) -> None:
                if _kind == "envs":
                    key, value = args  # register(prefix, factory)
                else:
                    (value,) = args  # register(cls)
                    key = getattr(value, f"{_kind[:-1]}_id", None)
                    if not isinstance(key, str):
                        raise PluginError(f"plugin {_owner!r} registered {value!r} without a string {_kind[:-1]}_id")
                if key in _table:
                    first = reg.owners[(_kind, key)]
                    raise PluginError(f"{_kind[:-1]} id {key!r} is registered by both {first!r} and {_owner!r}")
                _table[key] = value
                reg.owners[(_kind, key)] = _owner
                by_name[_owner].ids.setdefault(_kind, []).append(key)

            try:
                impl.function(register=register)
            except PluginError:
                raise
            except Exception as exc:
                raise PluginError(f"plugin {owner!r} raised in {hook_name}: {exc.__class__.__name__}: {exc}") from exc
    return reg


def get_registry() -> Registry:
    """What all loaded plugins registered (built once per process)."""
    global _registry
    if _registry is None:
        pm = get_plugin_manager()
        _registry = _collect(pm, _infos)
    return _registry


def reset() -> None:
    """Forget loaded plugins (tests use this after changing the environment)."""
    global _pm, _registry, _infos
    _pm, _registry, _infos = None, None, []


def env_factory(name: str) -> Callable[..., Any]:
    """The registered factory for a scene name such as ``apartment-7`` (longest prefix wins)."""
    envs = get_registry().envs
    matches = [p for p in envs if name == p or name.startswith(p + "-")]
    if not matches:
        known = ", ".join(f"{p}-<...>" for p in sorted(envs)) or "none"
        raise PluginError(f"unknown scene {name!r}; registered scene families: {known}")
    return envs[max(matches, key=len)]


def make_env(name: str, **options: Any) -> Any:
    """Build the environment for a scene name such as ``apartment-7``."""
    return env_factory(name)(name, **options)


def make_codec(codec_id: str, **options: Any) -> Any:
    """Build the registered codec ``codec_id`` (``pixel``, ``sd-vae``, ``taesd`` or a plugin's) with its options."""
    codecs = get_registry().codecs
    if codec_id not in codecs:
        raise ConfigError(f"model.codec: got {codec_id!r}, expected one of {sorted(codecs)}")
    return codecs[codec_id](**options)
