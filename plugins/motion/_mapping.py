"""Mapping of a mocap file's joints to the 20 canonical joints (docs/motion.md).

A *point name* is either a joint name (the joint's origin, i.e. the start of the bone named
after it) or ``"<joint>/end"``: the End Site below that joint (BVH) or the end of that bone
(ASF). Each canonical joint has a list of candidate point names, tried in order; names match
case-insensitively and ignore a namespace prefix (``mixamorig:Hips`` matches ``Hips``).
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from recogpose_core import CANONICAL_JOINTS, ConfigError, InputError

__all__ = ["CMU_JOINT_MAP", "MIXAMO_JOINT_MAP", "JOINT_MAPS", "resolve_joint_map", "point_key",
           "check_joint_map_keys"]


def _sided(table: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    out = {}
    for name, cands in table.items():
        if "{s}" in name:
            for side, letter, word in (("l", "l", "Left"), ("r", "r", "Right")):
                out[name.format(s=side)] = tuple(c.format(s=letter, S=word) for c in cands)
        else:
            out[name] = cands
    return {n: out[n] for n in CANONICAL_JOINTS}


CMU_JOINT_MAP: dict[str, tuple[str, ...]] = _sided({
    "pelvis": ("hips", "root"),
    "thorax": ("lowerneck", "thorax/end", "thorax"),
    "neck": ("upperneck",),
    "head": ("head/end",),
    "{s}_shoulder": ("{s}humerus",),
    "{s}_elbow": ("{s}radius",),
    "{s}_wrist": ("{s}hand", "{s}wrist"),
    "{s}_hand": ("{s}fingers/end", "{s}hand/end", "{s}fingers", "{s}hand"),
    "{s}_hip": ("{s}femur",),
    "{s}_knee": ("{s}tibia",),
    "{s}_ankle": ("{s}foot",),
    "{s}_toe": ("{s}toes/end", "{s}toes"),
})
"""CMU names (ASF bone names, and BVH files converted from them) -> candidate point names."""

MIXAMO_JOINT_MAP: dict[str, tuple[str, ...]] = _sided({
    "pelvis": ("Hips",),
    "thorax": ("Neck",),
    "neck": ("Head",),
    "head": ("HeadTop_End", "Head/end"),
    "{s}_shoulder": ("{S}Arm",),
    "{s}_elbow": ("{S}ForeArm",),
    "{s}_wrist": ("{S}Hand",),
    "{s}_hand": ("{S}HandMiddle4", "{S}HandMiddle3", "{S}HandMiddle2", "{S}HandMiddle1", "{S}Hand/end"),
    "{s}_hip": ("{S}UpLeg",),
    "{s}_knee": ("{S}Leg",),
    "{s}_ankle": ("{S}Foot",),
    "{s}_toe": ("{S}Toe_End", "{S}ToeBase/end", "{S}ToeBase"),
})
"""Mixamo-style names (``Hips``, ``LeftUpLeg``, ...; any ``prefix:`` is ignored)."""

JOINT_MAPS: dict[str, dict[str, tuple[str, ...]]] = {"cmu": CMU_JOINT_MAP, "mixamo": MIXAMO_JOINT_MAP}
"""Built-in naming schemes, tried in this order by ``naming="auto"``."""


def check_joint_map_keys(joint_map):
    """Pydantic validator of a ``joint_map`` param: every key must be a canonical joint."""
    bad = sorted(set(joint_map or {}) - set(CANONICAL_JOINTS))
    if bad:
        raise ValueError(f"unknown canonical joint(s) {', '.join(bad)}; the canonical joints are: "
                         f"{', '.join(CANONICAL_JOINTS)}")
    return joint_map


def point_key(name: str) -> str:
    """Normalized lookup key of a point name: lower case, namespace prefix dropped."""
    base, sep, end = name.partition("/")
    base = base.rsplit(":", 1)[-1]
    return (base + sep + end).strip().lower()


def _resolve_one(table: Mapping[str, Sequence[str]], lookup: Mapping[str, int]):
    idx, missing = [], []
    for cname in CANONICAL_JOINTS:
        hit = next((lookup[point_key(c)] for c in table[cname] if point_key(c) in lookup), None)
        if hit is None:
            missing.append(cname)
        idx.append(hit)
    return idx, missing


def resolve_joint_map(
    point_names: Sequence[str],
    *,
    naming: str = "auto",
    joint_map: Mapping[str, str | Sequence[str]] | None = None,
    where: str = "",
) -> np.ndarray:
    """Index of the point giving each canonical joint.

    Parameters
    ----------
    point_names : sequence of str
        The file's points (joint names and ``"<joint>/end"`` names), in the order of the
        position array they index.
    naming : {"auto", "cmu", "mixamo"}
        Built-in table to use; ``"auto"`` takes the first that resolves every joint.
    joint_map : mapping, optional
        Canonical joint name -> point name (or list of candidates), overriding the table.
    where : str
        File name for error messages.

    Returns
    -------
    ndarray of shape (20,), int64

    Raises
    ------
    ConfigError
        ``joint_map`` names a joint that is not canonical.
    InputError
        Some canonical joints are not found; the message lists them, the candidates that
        were looked for, the file's joints, and how to pass ``joint_map``.
    """
    lookup: dict[str, int] = {}
    for i, n in enumerate(point_names):
        lookup.setdefault(point_key(n), i)
    override = {}
    try:
        check_joint_map_keys(joint_map)
    except ValueError as exc:
        raise ConfigError(f"joint_map: {exc}") from None
    for k, v in dict(joint_map or {}).items():
        override[k] = (v,) if isinstance(v, str) else tuple(v)
    names = list(JOINT_MAPS) if naming == "auto" else [naming]
    best = None
    for scheme in names:
        table = {**JOINT_MAPS[scheme], **override}
        idx, missing = _resolve_one(table, lookup)
        if not missing:
            return np.asarray(idx, dtype=np.int64)
        if best is None or len(missing) < len(best[2]):
            best = (scheme, table, missing)
    scheme, table, missing = best
    looked = "; ".join(f"{m} <- {' | '.join(table[m])}" for m in missing)
    joints = ", ".join(n for n in point_names if "/" not in n)
    prefix = f"{where}: " if where else ""
    raise InputError(
        f"{prefix}cannot map {len(missing)} canonical joint(s) with the {scheme!r} naming: {looked}. "
        f"The file's joints are: {joints}. Pass joint_map={{canonical name: file joint name}} "
        f"(a joint name, or '<joint>/end' for its End Site) for the missing ones."
    )
