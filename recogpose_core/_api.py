"""How a topic subpackage's ``__init__`` declares its API: the ``__all__`` of its modules."""

from __future__ import annotations

from types import ModuleType

__all__ = ["reexport"]


def reexport(namespace: dict, *modules: ModuleType) -> list[str]:
    """Put every name of each module's ``__all__`` into ``namespace``; return the names.

    A name two modules both export must be the same object (else ``ValueError``).
    """
    names: list[str] = []
    for module in modules:
        for name in module.__all__:
            value = getattr(module, name)
            if name in namespace and name in names and namespace[name] is not value:
                raise ValueError(f"{name!r} is exported by two modules ({module.__name__} and another)")
            namespace[name] = value
            if name not in names:
                names.append(name)
    return names
