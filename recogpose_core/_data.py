"""Data files shipped inside the package (``recogpose_core/data/``).

The bundled motion capture (provenance and terms in ``recogpose_core/data/mocap/README.md``
and ``recogpose_core/data/mocap/cmu_asfamc/README.md``), two sources:

* ``"bvh"``: ten CMU walking and running clips as BVH on one shared skeleton (the DMGNN
  conversion), named by motion: ``walk_01`` .. ``walk_05``, ``run_01`` .. ``run_05``;
* ``"asf_amc"``: original CMU ASF/AMC trials of several subjects, each on its own skeleton,
  named ``cmu_<subject>_<trial>`` after CMU's trial numbers (``cmu_07_01`` is
  ``cmu_asfamc/07_01.amc``, read with its subject's skeleton ``cmu_asfamc/07.asf``).

Config files name them ``"bundled:walk_01"``, ``"bundled:cmu_07_01"``.
"""

from __future__ import annotations

from pathlib import Path

from ._errors import InputError

__all__ = ["MOCAP_DIR", "ASF_AMC_DIR", "BUNDLED_SOURCES", "bundled_clip_path", "list_bundled_clips"]

MOCAP_DIR: Path = Path(__file__).resolve().parent / "data" / "mocap"
"""Folder of the bundled BVH clips."""

ASF_AMC_DIR: Path = MOCAP_DIR / "cmu_asfamc"
"""Folder of the bundled CMU ASF/AMC trials (``<subject>.asf``, ``<subject>_<trial>.amc``)."""

ASF_AMC_PREFIX = "cmu_"
"""Name prefix of the ASF/AMC clips: ``cmu_<subject>_<trial>``."""

BUNDLED_SOURCES: tuple[str, ...] = ("bvh", "asf_amc")
"""The two bundled sources, in the order :func:`list_bundled_clips` lists them."""


def _source_files(source: str) -> dict[str, Path]:
    if source == "bvh":
        return {p.stem: p for p in MOCAP_DIR.glob("*.bvh")}
    return {ASF_AMC_PREFIX + p.stem: p for p in ASF_AMC_DIR.glob("*.amc")}


def list_bundled_clips(*, source: str | None = None) -> tuple[str, ...]:
    """Names of the bundled clips.

    Parameters
    ----------
    source : {"bvh", "asf_amc"}, optional
        Only the clips of one source; default both, the BVH clips first.

    Returns
    -------
    tuple of str
        Sorted within each source, e.g. ``("run_01", ..., "walk_05", "cmu_02_01", ...)``.

    Raises
    ------
    ValueError
        Unknown ``source``.
    """
    if source is not None and source not in BUNDLED_SOURCES:
        raise ValueError(f"source must be one of {', '.join(BUNDLED_SOURCES)} or None, got {source!r}")
    sources = BUNDLED_SOURCES if source is None else (source,)
    return tuple(name for s in sources for name in sorted(_source_files(s)))


def bundled_clip_path(name: str) -> Path:
    """Path of a bundled clip.

    Parameters
    ----------
    name : str
        Clip name, with or without the ``bundled:`` prefix and the file suffix: ``walk_01``
        (BVH) or ``cmu_07_01`` (the AMC file; its skeleton ``07.asf`` lies beside it, where
        the ASF/AMC reader finds it).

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
    source = "asf_amc" if stem.startswith(ASF_AMC_PREFIX) else "bvh"
    suffix = ".amc" if source == "asf_amc" else ".bvh"
    if stem.endswith(suffix):
        stem = stem[: -len(suffix)]
    path = _source_files(source).get(stem) if "/" not in stem and "\\" not in stem else None
    if path is None:
        raise InputError(
            f"no bundled clip {name!r}; available: {', '.join(list_bundled_clips())} "
            f"(or give a path to your own .bvh/.amc file)"
        )
    return path
