"""The catalog of stage classes: ``(kind, name) -> class``, built from the hook results."""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Iterator, Mapping

from recogpose_core import STAGE_BASES, STAGE_KINDS, PluginError, StageParams
from recogpose_core.io import did_you_mean

from ._manager import RecogposePluginManager, make_plugin_manager

__all__ = ["CatalogEntry", "Catalog", "build_catalog", "load_catalog"]


@dataclass(frozen=True)
class CatalogEntry:
    """One registered stage class.

    Attributes
    ----------
    kind, name : str
        The stage's ``(kind, name)``.
    cls : type
        The stage class (a subclass of ``recogpose_core.STAGE_BASES[kind]``).
    distribution : str
        Distribution that registered it (``"recogpose"``, ``"recogpose-example-feature"``).
    plugin : str
        Plugin name in the plugin manager (``"<distribution>:<entry point>"``).
    """

    kind: str
    name: str
    cls: type
    distribution: str
    plugin: str

    @property
    def summary(self) -> str:
        """One-line doc of the class."""
        return self.cls.summary()


def _check_class(cls: Any, where: str) -> tuple[str, str]:
    """Validate one class returned by a hook; return its ``(kind, name)``."""
    if not isinstance(cls, type):
        raise PluginError(f"{where} returned {cls!r}, which is not a class; return the stage classes themselves")
    label = f"{cls.__module__}.{cls.__qualname__}"
    kind = getattr(cls, "kind", None)
    if kind not in STAGE_BASES:
        raise PluginError(
            f"{where}: class {label} has kind {kind!r}, which is not a stage kind; kinds: {', '.join(STAGE_KINDS)}"
        )
    base = STAGE_BASES[kind]
    if not issubclass(cls, base):
        raise PluginError(
            f"{where}: class {label} declares kind {kind!r} but does not subclass "
            f"recogpose_core.{base.__name__}; derive it from that base"
        )
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name or name != name.strip():
        raise PluginError(f"{where}: class {label} needs a non-empty string class attribute 'name', got {name!r}")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise PluginError(f"{where}: class {label} ({kind} {name!r}) is abstract; implement {missing}")
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and issubclass(params, StageParams)):
        raise PluginError(
            f"{where}: class {label} ({kind} {name!r}) has Params={params!r}; "
            "it must be a subclass of recogpose_core.StageParams"
        )
    return kind, name


class Catalog:
    """Registered stage classes by kind and name (read-only).

    Build it with :func:`build_catalog` (from a plugin manager) or :func:`load_catalog`
    (installed plugins).
    """

    def __init__(self, entries: Mapping[tuple[str, str], CatalogEntry]):
        self._entries = MappingProxyType(dict(entries))

    def _check_kind(self, kind: str) -> None:
        if kind not in STAGE_BASES:
            raise PluginError(
                f"unknown stage kind {kind!r}{did_you_mean(kind, STAGE_KINDS)}; kinds: {', '.join(STAGE_KINDS)}"
            )

    def names(self, kind: str) -> tuple[str, ...]:
        """Sorted plugin names of one kind."""
        self._check_kind(kind)
        return tuple(sorted(n for k, n in self._entries if k == kind))

    def entry(self, kind: str, name: str) -> CatalogEntry:
        """The :class:`CatalogEntry` of ``(kind, name)``.

        Raises
        ------
        PluginError
            Unknown kind (lists the kinds) or unknown name (names the registry, the missing
            key and the available names).
        """
        self._check_kind(kind)
        try:
            return self._entries[(kind, name)]
        except KeyError:
            pass
        available = self.names(kind)
        if available:
            have = f"available: {', '.join(available)}"
        else:
            have = f"no installed package offers a {kind} plugin"
        raise PluginError(f"{kind} registry has no plugin {name!r}{did_you_mean(str(name), available)}; {have}")

    def get(self, kind: str, name: str) -> type:
        """The stage class registered as ``(kind, name)`` (see :meth:`entry` for errors)."""
        return self.entry(kind, name).cls

    def __contains__(self, key: tuple[str, str]) -> bool:
        return key in self._entries

    def __iter__(self) -> Iterator[CatalogEntry]:
        """Entries sorted by kind (in :data:`STAGE_KINDS` order) then name."""
        order = {k: i for i, k in enumerate(STAGE_KINDS)}
        return iter(sorted(self._entries.values(), key=lambda e: (order[e.kind], e.name)))

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Catalog({len(self)} stage classes)"


def build_catalog(pm: RecogposePluginManager) -> Catalog:
    """Call ``register_stage_classes`` of every plugin and check what it returns.

    Each hook implementation is called on its own so that every class is attributed to
    the distribution that registered it.

    Raises
    ------
    PluginError
        A hook raises or returns something that is not a list of stage classes; a class
        has no valid kind/name/Params, does not subclass ``STAGE_BASES[kind]``, or is
        abstract; two distributions register the same ``(kind, name)``.
    """
    entries: dict[tuple[str, str], CatalogEntry] = {}
    for impl in pm.hook.register_stage_classes.get_hookimpls():  # registration order
        plugin_name = impl.plugin_name
        dist = pm.distribution_of(plugin_name)
        where = f"plugin {plugin_name!r} (distribution {dist!r}) register_stage_classes()"
        try:
            result = impl.function()
        except Exception as exc:
            raise PluginError(f"{where} raised {type(exc).__name__}: {exc}") from exc
        if result is None:
            continue
        if isinstance(result, (str, bytes, type)) or not hasattr(result, "__iter__"):
            raise PluginError(f"{where} must return a list of stage classes, got {result!r}")
        for cls in result:
            kind, name = _check_class(cls, where)
            new = CatalogEntry(kind, name, cls, dist, plugin_name)
            old = entries.get((kind, name))
            if old is not None:
                if old.cls is cls:
                    continue
                raise PluginError(
                    f"duplicate {kind} plugin {name!r}: registered by distribution {old.distribution!r} "
                    f"({old.cls.__module__}.{old.cls.__qualname__}) and by distribution {dist!r} "
                    f"({cls.__module__}.{cls.__qualname__}); uninstall one of them or rename its stage"
                )
            entries[(kind, name)] = new
    return Catalog(entries)


def load_catalog(*, plugins=()) -> Catalog:
    """Catalog of the installed plugins (entry points) plus ``plugins`` registered directly."""
    return build_catalog(make_plugin_manager(plugins=plugins))
