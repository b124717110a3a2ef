"""Two small helpers shared by the config layer and the body model: deep merge, suggestions."""

from __future__ import annotations

import difflib
from typing import Any, Callable, Iterable, Mapping

__all__ = ["deep_merge", "did_you_mean"]


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any], *,
               replaces: Callable[[Mapping, Mapping], bool] | None = None) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``: tables merge key by key, other values replace.

    Parameters
    ----------
    base, over : mapping
    replaces : callable, optional, keyword-only
        ``replaces(old_table, new_table) -> bool``: the new table replaces the old one whole
        instead of merging into it (a config's stage table naming another plugin).

    Returns
    -------
    dict
        A new dict; ``base`` and ``over`` are not changed.
    """
    out = dict(base)
    for key, value in over.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            start = {} if replaces is not None and replaces(old, value) else old
            out[key] = deep_merge(start, value, replaces=replaces)
        else:
            out[key] = value
    return out


def did_you_mean(name: Any, options: Iterable[Any]) -> str:
    """``" (did you mean 'x'?)"`` for the option closest to ``name``, or ``""``."""
    close = difflib.get_close_matches(str(name), [str(o) for o in options], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
