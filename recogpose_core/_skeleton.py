"""Joint sets shared by every stage.

The internal pose uses :data:`CANONICAL_JOINTS` (20 points): the 15 HumanEva joints plus
the extra points the body model needs (neck, hands, toes). Output and evaluation use the
15 :data:`HUMANEVA_JOINTS`, in the order of the track file format (docs/formats.md).
"""

__all__ = [
    "CANONICAL_JOINTS",
    "HUMANEVA_JOINTS",
    "HUMANEVA_INDEX",
    "LEFT_RIGHT_SWAP",
    "CANONICAL_PARENTS",
    "HUMANEVA_PARENTS",
    "joint_index",
]

CANONICAL_JOINTS: tuple[str, ...] = (
    "pelvis", "thorax", "neck", "head",
    "l_shoulder", "l_elbow", "l_wrist", "l_hand",
    "r_shoulder", "r_elbow", "r_wrist", "r_hand",
    "l_hip", "l_knee", "l_ankle", "l_toe",
    "r_hip", "r_knee", "r_ankle", "r_toe",
)
"""Canonical joint names, in array order. ``head`` is the top of the head."""

HUMANEVA_JOINTS: tuple[str, ...] = (
    "pelvis", "thorax", "head",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_hip", "l_knee", "l_ankle",
    "r_hip", "r_knee", "r_ankle",
)
"""The 15 HumanEva joints, in the track file's order."""

HUMANEVA_INDEX: tuple[int, ...] = tuple(CANONICAL_JOINTS.index(n) for n in HUMANEVA_JOINTS)
"""Index of each HumanEva joint in :data:`CANONICAL_JOINTS`."""


def _swap_name(name: str) -> str:
    if name.startswith("l_"):
        return "r_" + name[2:]
    if name.startswith("r_"):
        return "l_" + name[2:]
    return name


LEFT_RIGHT_SWAP: tuple[int, ...] = tuple(
    CANONICAL_JOINTS.index(_swap_name(n)) for n in CANONICAL_JOINTS
)
"""Permutation of canonical joints that exchanges left and right."""

_PARENT_NAMES = {
    "pelvis": None, "thorax": "pelvis", "neck": "thorax", "head": "neck",
    "l_shoulder": "thorax", "l_elbow": "l_shoulder", "l_wrist": "l_elbow", "l_hand": "l_wrist",
    "r_shoulder": "thorax", "r_elbow": "r_shoulder", "r_wrist": "r_elbow", "r_hand": "r_wrist",
    "l_hip": "pelvis", "l_knee": "l_hip", "l_ankle": "l_knee", "l_toe": "l_ankle",
    "r_hip": "pelvis", "r_knee": "r_hip", "r_ankle": "r_knee", "r_toe": "r_ankle",
}

CANONICAL_PARENTS: tuple[int, ...] = tuple(
    -1 if _PARENT_NAMES[n] is None else CANONICAL_JOINTS.index(_PARENT_NAMES[n])
    for n in CANONICAL_JOINTS
)
"""Parent of each canonical joint (-1 for the pelvis): the bones of the canonical skeleton."""


_HUMANEVA_PARENT_NAMES = {"head": "thorax"}  # the track's 15 joints skip the neck

HUMANEVA_PARENTS: tuple[int, ...] = tuple(
    -1 if n == "pelvis" else HUMANEVA_JOINTS.index(_HUMANEVA_PARENT_NAMES.get(n, _PARENT_NAMES[n]))
    for n in HUMANEVA_JOINTS
)
"""Parent of each of the 15 :data:`HUMANEVA_JOINTS` (-1 for the pelvis): the bones of a track's
skeleton (the head's bone runs from the thorax, over the neck, to the top of the head)."""


def joint_index(name: str) -> int:
    """Index of a canonical joint by name; a clear ``KeyError`` listing the names otherwise."""
    try:
        return CANONICAL_JOINTS.index(name)
    except ValueError:
        raise KeyError(f"unknown joint {name!r}; known joints: {', '.join(CANONICAL_JOINTS)}") from None
