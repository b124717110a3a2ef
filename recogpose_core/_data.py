"""Data files shipped inside the package (``recogpose_core/data/``).

The bundled motion capture: ten CMU walking and running clips as BVH (see
``recogpose_core/data/mocap/README.md`` for provenance and terms). Config files name them
``"bundled:walk_01"``.
"""

from __future__ import annotations

from pathlib import Path

from ._errors import InputError

__all__ = ["MOCAP_DIR", "bundled_clip_path", "list_bundled_clips"]

MOCAP_DIR: Path = Path(__file__).resolve().parent / "data" / "mocap"
"""Folder of the bundled BVH clips."""


def list_bundled_clips() -> tuple[str, ...]:
    """Names of the bundled clips (file stems, sorted), e.g. ``("run_01", ..., "walk_05")``."""
    return tuple(sorted(p.stem for p in MOCAP_DIR.glob("*.bvh")))


def bundled_clip_path(name: str) -> Path:
    """Path of a bundled clip.

    Parameters
    ----------
    name : str
        Clip name, with or without the ``bundled:`` prefix and the ``.bvh`` suffix.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    InputError
        No such clip; the message lists the available names.
    """
    stem = str(name)
    if stem.startswith("bundled:"):
        stem = stem[len("bundled:"):]
    if stem.endswith(".bvh"):
        stem = stem[:-4]
    path = MOCAP_DIR / f"{stem}.bvh"
    if "/" in stem or "\\" in stem or not path.is_file():
        raise InputError(
            f"no bundled clip {name!r}; available: {', '.join(list_bundled_clips())} "
            f"(or give a path to your own .bvh/.amc file)"
        )
    return path
