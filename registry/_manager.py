"""The pluggy plugin manager of recogpose and entry-point discovery.

Plugins are found ONLY through the entry-point group ``recogpose.plugins``
(:data:`recogpose_core.hookspecs.ENTRY_POINT_GROUP`); the built-in plugins register through
that same group as any third-party package. Nothing is loaded on import: call
:func:`make_plugin_manager` (or :func:`recogpose_registry.load_catalog`).
"""

from __future__ import annotations

import importlib.metadata as _md
from dataclasses import dataclass
from typing import Any, Iterable

import pluggy

from recogpose_core import PluginError
from recogpose_core.hookspecs import ENTRY_POINT_GROUP, PROJECT_NAME, RecogposeSpec

__all__ = [
    "DiscoveredEntryPoint",
    "RecogposePluginManager",
    "discover_entry_points",
    "make_plugin_manager",
]


@dataclass(frozen=True)
class DiscoveredEntryPoint:
    """One entry point of the plugin group, with the distribution that declares it.

    Attributes
    ----------
    name : str
        Entry-point name (``"features"``).
    value : str
        What it points to (``"recogpose_plugins.features"``).
    distribution : str
        Name of the installed distribution declaring it (``"recogpose"``).
    entry_point : importlib.metadata.EntryPoint
        The entry point itself (``load()`` imports the plugin module).
    """

    name: str
    value: str
    distribution: str
    entry_point: _md.EntryPoint

    def load(self) -> Any:
        """Import and return the plugin object the entry point names."""
        return self.entry_point.load()


def _dist_name(ep: _md.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "<unknown distribution>"
    try:
        return dist.metadata["Name"] or dist.name
    except Exception:  # pragma: no cover - broken metadata
        return getattr(dist, "name", "<unknown distribution>")


def discover_entry_points(group: str = ENTRY_POINT_GROUP) -> list[DiscoveredEntryPoint]:
    """List the installed entry points of ``group``, each with its distribution name.

    The same distribution found twice on ``sys.path`` (e.g. an editable install plus a copy)
    is listed once. Tests replace this function (monkeypatch) to fake installed plugins.

    Returns
    -------
    list of DiscoveredEntryPoint
        Sorted by ``(distribution, name)`` so loading order is deterministic.
    """
    seen: set[tuple[str, str, str]] = set()
    found = []
    for ep in _md.entry_points(group=group):
        item = DiscoveredEntryPoint(ep.name, ep.value, _dist_name(ep), ep)
        key = (item.distribution.lower().replace("_", "-"), item.name, item.value)
        if key in seen:
            continue
        seen.add(key)
        found.append(item)
    return sorted(found, key=lambda d: (d.distribution, d.name))


class RecogposePluginManager(pluggy.PluginManager):
    """A :class:`pluggy.PluginManager` that remembers which distribution each plugin came from."""

    def __init__(self) -> None:
        super().__init__(PROJECT_NAME)
        self.add_hookspecs(RecogposeSpec)
        self._distributions: dict[str, str] = {}

    def register_plugin(self, plugin: Any, *, name: str, distribution: str) -> None:
        """Register ``plugin`` under ``name``; a clear :class:`PluginError` if that fails.

        Parameters
        ----------
        plugin : module or object
            Implements hooks of :class:`recogpose_core.hookspecs.RecogposeSpec`.
        name : str
            Unique plugin name (``"<distribution>:<entry point>"`` for entry points).
        distribution : str
            Reported in error messages and by ``recogpose plugins``.
        """
        if self.is_registered(plugin):
            other = self.get_name(plugin)
            raise PluginError(
                f"plugin {name!r} (distribution {distribution!r}) is the same object as the already "
                f"registered plugin {other!r} (distribution {self._distributions.get(other, '?')!r}); "
                "declare each plugin module in one entry point only"
            )
        try:
            self.register(plugin, name=name)
        except ValueError as exc:  # pluggy: name already used
            raise PluginError(f"cannot register plugin {name!r} of distribution {distribution!r}: {exc}") from None
        self._distributions[name] = distribution
        try:
            self.check_pending()
        except pluggy.PluginValidationError as exc:
            self.unregister(name=name)
            raise PluginError(
                f"plugin {name!r} of distribution {distribution!r} implements an unknown hook: {exc}; "
                "the only recogpose hook is register_stage_classes()"
            ) from None

    def distribution_of(self, plugin_name: str) -> str:
        """Distribution name of a registered plugin (``"<unknown>"`` if it was not recorded)."""
        return self._distributions.get(plugin_name, "<unknown>")


def make_plugin_manager(
    *, load_entry_points: bool = True, plugins: Iterable[Any] = ()
) -> RecogposePluginManager:
    """Build a plugin manager with the recogpose hookspecs and the installed plugins.

    Parameters
    ----------
    load_entry_points : bool, default True
        Load every entry point of the group ``recogpose.plugins``.
    plugins : iterable of module or object, optional
        Extra plugins registered directly (tests, embedding applications); each may also be
        a ``(plugin, distribution_name)`` pair. Reported as distribution ``"<direct>"``
        unless a name is given.

    Returns
    -------
    RecogposePluginManager

    Raises
    ------
    PluginError
        An entry point fails to import (the message names the distribution, the entry
        point and the exception), or a plugin implements an unknown hook.
    """
    pm = RecogposePluginManager()
    if load_entry_points:
        for dep in discover_entry_points():
            try:
                plugin = dep.load()
            except Exception as exc:
                raise PluginError(
                    f"plugin entry point {dep.name!r} = {dep.value!r} of distribution {dep.distribution!r} "
                    f"failed to import: {type(exc).__name__}: {exc}; fix or uninstall that package"
                ) from exc
            pm.register_plugin(plugin, name=f"{dep.distribution}:{dep.name}", distribution=dep.distribution)
    for i, item in enumerate(plugins):
        if isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], str):
            plugin, dist = item
        else:
            plugin, dist = item, "<direct>"
        label = getattr(plugin, "__name__", type(plugin).__name__)
        pm.register_plugin(plugin, name=f"{dist}:{label}#{i}", distribution=dist)
    return pm
