"""BVH (Biovision Hierarchy) reader: the ``bvh`` MotionSource plugin (section 2.2).

Grammar (tokens may be split over lines in any way; errors name the line)::

    HIERARCHY
    ROOT name { OFFSET x y z  CHANNELS n c1 .. cn  (JOINT name {...} | End Site { OFFSET x y z })* }
    MOTION
    Frames: F
    Frame Time: dt
    F lines of sum(n) numbers

Forward kinematics: a node's global transform is ``parent x translate(OFFSET + position
channels) x R(c1) x R(c2) x ...`` with the rotation channels taken in the order the file
lists them (so ``Zrotation Xrotation Yrotation`` gives ``Rz @ Rx @ Ry``). Position channels
are allowed on any joint and add to its OFFSET (or replace it, ``position_channels="replace"``).
Angles are degrees.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Mapping

import numpy as np
import pydantic

from recogpose_core import InputError, MotionClip, MotionSource, StageParams

from ._kinematics import euler_matrix, forward_kinematics
from ._mapping import check_joint_map_keys, resolve_joint_map

__all__ = ["BvhSource", "BvhData", "parse_bvh", "read_bvh", "frame_rate", "read_mocap_text"]

_ROT = {"xrotation": "x", "yrotation": "y", "zrotation": "z"}
_POS = {"xposition": 0, "yposition": 1, "zposition": 2}


@dataclass(frozen=True)
class BvhData:
    """A parsed BVH file (before forward kinematics).

    Attributes
    ----------
    names : tuple of str
        Every node in file order: joints, and End Sites named ``"<parent>/end"``.
    parents : tuple of int
        Parent node index, -1 for a root.
    is_end : tuple of bool
        True for End Sites.
    offsets : ndarray of shape (N, 3), float64
        OFFSET of each node, file units.
    channels : tuple of tuple of str
        Channel names of each node (lower case, e.g. ``"zrotation"``), in file order.
    frame_time : float
        Seconds per frame.
    motion : ndarray of shape (F, C), float64
        The MOTION values, one column per channel in hierarchy order.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    is_end: tuple[bool, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    frame_time: float
    motion: np.ndarray

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def forward_kinematics(self, motion: np.ndarray | None = None, *, position_channels: str = "add"):
        """Positions and rotations of every node.

        Parameters
        ----------
        motion : ndarray of shape (F, C), optional
            Channel values (default: the file's). Zeros give the rest pose.
        position_channels : {"add", "replace"}
            A position channel adds to the joint's OFFSET (``"add"``, the rule of the
            bundled clips) or replaces that OFFSET component (``"replace"``, the tools that
            write absolute root positions). The two agree when the OFFSETs of joints with
            position channels are zero, as for the usual root.

        Returns
        -------
        positions : ndarray of shape (F, N, 3), float64
            Global node positions, file units.
        local_rotations : ndarray of shape (F, N, 3, 3), float64
            Rotation of each node relative to its parent (identity for End Sites).
        """
        m = self.motion if motion is None else np.asarray(motion, dtype=np.float64)
        f, n = m.shape[0], len(self.names)
        trans = np.broadcast_to(self.offsets, (f, n, 3)).copy()
        rots = np.broadcast_to(np.eye(3), (f, n, 3, 3)).copy()
        col = 0
        for j, chans in enumerate(self.channels):
            rot_cols, rot_axes = [], ""
            for c in chans:
                if c in _POS:
                    if position_channels == "replace":
                        trans[:, j, _POS[c]] = m[:, col]
                    else:
                        trans[:, j, _POS[c]] += m[:, col]
                else:
                    rot_cols.append(col)
                    rot_axes += _ROT[c]
                col += 1
            if rot_axes:
                rots[:, j] = euler_matrix(np.deg2rad(m[:, rot_cols]), rot_axes)
        pos, _ = forward_kinematics(self.parents, trans, rots)
        return pos, rots


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers."""

    def __init__(self, lines: list[str], where: str):
        self.where = where
        self.lines = lines
        self.toks: list[tuple[str, int]] = []
        self.motion_line = None
        for no, line in enumerate(lines, 1):
            parts = line.replace("{", " { ").replace("}", " } ").split()
            if parts and parts[0].upper() == "MOTION":
                self.motion_line = no
                break
            self.toks.extend((p, no) for p in parts)
        self.i = 0

    def error(self, expected: str, lineno: int | None = None):
        if lineno is None:
            lineno = self.toks[self.i][1] if self.i < len(self.toks) else (
                self.motion_line or max(1, len(self.lines)))
        got = self.lines[lineno - 1].strip() if 0 < lineno <= len(self.lines) else "end of file"
        raise InputError(f"{self.where}:{lineno}: expected {expected}, got {got!r}")

    def peek(self) -> str | None:
        return self.toks[self.i][0] if self.i < len(self.toks) else None

    def take(self, expected: str) -> tuple[str, int]:
        if self.i >= len(self.toks):
            self.error(expected)
        tok = self.toks[self.i]
        self.i += 1
        return tok

    def expect(self, word: str, expected: str | None = None) -> int:
        tok, no = self.take(expected or repr(word))
        if tok.upper() != word.upper():
            self.i -= 1
            self.error(expected or repr(word))
        return no

    def floats(self, n: int, expected: str) -> np.ndarray:
        start = self.i
        vals = []
        for _ in range(n):
            if self.i >= len(self.toks):
                self.i = start
                self.error(expected)
            tok, _no = self.toks[self.i]
            try:
                vals.append(float(tok))
            except ValueError:
                self.i = start
                self.error(expected, self.toks[start][1] if start < len(self.toks) else None)
            self.i += 1
        return np.asarray(vals, dtype=np.float64)


def _parse_node(t: _Tokens, parent: int, name: str, out: dict) -> None:
    idx = len(out["names"])
    out["names"].append(name)
    out["parents"].append(parent)
    out["is_end"].append(False)
    t.expect("{", f"'{{' after joint {name!r}")
    t.expect("OFFSET", "'OFFSET x y z'")
    out["offsets"].append(t.floats(3, "'OFFSET x y z'"))
    no = t.expect("CHANNELS", f"'CHANNELS n ...' for joint {name!r}")
    try:
        n = int(t.take("a channel count")[0])
    except ValueError:
        t.error("'CHANNELS n name1 .. namen' with an integer n", no)
    if not 0 <= n <= 6:
        t.error(f"a channel count between 0 and 6 for joint {name!r}", no)
    chans = []
    for _ in range(n):
        tok, cno = t.take(f"{n} channel names")
        c = tok.lower()
        if c not in _ROT and c not in _POS:
            t.error(f"{n} channel names (Xposition .. Zrotation) for joint {name!r}", cno)
        if c in chans:
            t.error(f"distinct channel names for joint {name!r} ({tok} repeated)", cno)
        chans.append(c)
    out["channels"].append(tuple(chans))
    while True:
        tok = t.peek()
        if tok is None:
            t.error(f"'}}' closing joint {name!r}")
        up = tok.upper()
        if up == "}":
            t.i += 1
            return
        if up == "JOINT":
            _, jno = t.take("JOINT")
            words = []
            while t.peek() not in (None, "{") and t.toks[t.i][1] == jno:
                words.append(t.take("a joint name")[0])
            if not words:
                t.error("'JOINT name'", jno)
            _parse_node(t, idx, " ".join(words), out)
        elif up == "END":
            _, eno = t.take("End Site")
            t.expect("SITE", "'End Site'")
            t.expect("{", "'{' after End Site")
            t.expect("OFFSET", "'OFFSET x y z' in End Site")
            off = t.floats(3, "'OFFSET x y z' in End Site")
            t.expect("}", "'}' closing End Site")
            n_ends = sum(1 for k in out["names"] if k.startswith(f"{name}/end"))
            out["names"].append(f"{name}/end" if n_ends == 0 else f"{name}/end{n_ends + 1}")
            out["parents"].append(idx)
            out["is_end"].append(True)
            out["offsets"].append(off)
            out["channels"].append(())
        else:
            t.error(f"'JOINT name', 'End Site' or '}}' in joint {name!r}")


def parse_bvh(text: str, *, where: str = "<bvh>") -> BvhData:
    """Parse BVH text.

    Parameters
    ----------
    text : str
        File content.
    where : str
        File name used in error messages (``walk.bvh:12: expected ...``).

    Returns
    -------
    BvhData

    Raises
    ------
    InputError
        Malformed file: the line number and what was expected.
    """
    lines = text.splitlines()
    t = _Tokens(lines, where)
    t.expect("HIERARCHY", "'HIERARCHY' as the first word of a BVH file")
    out = {"names": [], "parents": [], "is_end": [], "offsets": [], "channels": []}
    while t.peek() is not None and t.peek().upper() == "ROOT":
        _, rno = t.take("ROOT")
        words = []
        while t.peek() not in (None, "{") and t.toks[t.i][1] == rno:
            words.append(t.take("a root name")[0])
        if not words:
            t.error("'ROOT name'", rno)
        _parse_node(t, -1, " ".join(words), out)
    if not out["names"]:
        t.error("'ROOT name'")
    if t.peek() is not None:
        t.error("'ROOT name' or 'MOTION' after the hierarchy")
    if t.motion_line is None:
        raise InputError(f"{where}:{len(lines)}: expected 'MOTION' after the hierarchy, got end of file")
    dup = {n for n in out["names"] if out["names"].count(n) > 1}
    if dup:
        raise InputError(f"{where}: joint names must be unique; repeated: {', '.join(sorted(dup))}")

    # MOTION section, line based
    no = t.motion_line
    rest = [(i, lines[i - 1].strip()) for i in range(no + 1, len(lines) + 1)]
    rest = [(i, s) for i, s in rest if s]
    frames, frame_time = None, None
    for key, label in (("frames", "'Frames: n'"), ("frame time", "'Frame Time: seconds'")):
        if not rest:
            raise InputError(f"{where}:{len(lines)}: expected {label}, got end of file")
        i, s = rest.pop(0)
        head, sep, val = s.partition(":")
        if not sep or head.strip().lower() != key:
            raise InputError(f"{where}:{i}: expected {label}, got {s!r}")
        try:
            if key == "frames":
                frames = int(val)
            else:
                frame_time = float(val)
        except ValueError:
            raise InputError(f"{where}:{i}: expected {label}, got {s!r}") from None
    if frames is None or frames <= 0:
        raise InputError(f"{where}:{no + 1}: expected a positive frame count, got Frames: {frames}")
    if not frame_time or frame_time <= 0 or not np.isfinite(frame_time):
        raise InputError(f"{where}: Frame Time must be a positive number of seconds, got {frame_time}")
    n_ch = sum(len(c) for c in out["channels"])
    if len(rest) != frames:
        last = rest[-1][0] if rest else no
        raise InputError(
            f"{where}:{last}: 'Frames: {frames}' but the file has {len(rest)} frame lines; "
            f"correct the Frames line or the motion data"
        )
    split = [s.split() for _, s in rest]
    for (i, s), vals in zip(rest, split):
        if len(vals) != n_ch:
            raise InputError(
                f"{where}:{i}: expected {n_ch} channel values (the CHANNELS of the hierarchy), "
                f"got {len(vals)}"
            )
    try:
        motion = np.array([v for vals in split for v in vals], dtype=np.float64).reshape(frames, n_ch)
    except ValueError:
        for (i, s), vals in zip(rest, split):
            try:
                np.array(vals, dtype=np.float64)
            except ValueError:
                raise InputError(f"{where}:{i}: expected {n_ch} numbers, got {s[:80]!r}") from None
        raise
    if not np.isfinite(motion).all():
        r = int(np.flatnonzero(~np.isfinite(motion).all(axis=1))[0])
        raise InputError(f"{where}:{rest[r][0]}: expected finite numbers, got {rest[r][1][:80]!r}")
    return BvhData(
        names=tuple(out["names"]),
        parents=tuple(out["parents"]),
        is_end=tuple(out["is_end"]),
        offsets=np.asarray(out["offsets"], dtype=np.float64).reshape(-1, 3),
        channels=tuple(out["channels"]),
        frame_time=float(frame_time),
        motion=motion,
    )


def frame_rate(frame_time: float) -> float:
    """Frames per second of a ``Frame Time``, snapped to the integer rate it rounds
    (``0.0083333`` -> 120.0) when within 1e-4 relative, so resampling lands on frames."""
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(fps - r) <= 1e-4 * fps else float(fps)


def read_mocap_text(path) -> tuple[str, Path]:
    """Text of a mocap file; :class:`~recogpose_core.InputError` if missing or unreadable."""
    p = Path(os.fspath(path))
    if not p.is_file():
        raise InputError(f"{p}: no such mocap file; check the path")
    try:
        return p.read_text(encoding="utf-8", errors="replace"), p
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from None


def read_bvh(
    path,
    *,
    naming: str = "auto",
    joint_map: Mapping[str, str] | None = None,
    cm_per_unit: float = 1.0,
    position_channels: str = "add",
) -> MotionClip:
    """Read a BVH file into a :class:`MotionClip` (positions in cm, canonical joints mapped).

    Parameters
    ----------
    path : str or os.PathLike
    naming : {"auto", "cmu", "mixamo"}
        Built-in joint-name table (see ``docs/motion.md``).
    joint_map : mapping of str to str, optional
        Canonical joint -> file point name (joint name or ``"<joint>/end"``), overriding the table.
    cm_per_unit : float
        Centimetres per file length unit (1.0 for the bundled CMU clips).
    position_channels : {"add", "replace"}
        Whether position channels add to the OFFSET or replace it (see
        :meth:`BvhData.forward_kinematics`).

    Returns
    -------
    MotionClip
        ``positions`` (F, J, 3) and ``canonical`` (F, 20, 3) float64 cm, ``rotations``
        (F, J, 3, 3) local rotations; J counts joints, not End Sites.
    """
    text, p = read_mocap_text(path)
    data = parse_bvh(text, where=p.name)
    if position_channels not in ("add", "replace"):
        raise ValueError(f"position_channels must be 'add' or 'replace', got {position_channels!r}")
    pos, rots = data.forward_kinematics(position_channels=position_channels)
    pos *= cm_per_unit
    canon_idx = resolve_joint_map(data.names, naming=naming, joint_map=joint_map, where=p.name)
    joints = [i for i, e in enumerate(data.is_end) if not e]
    remap = {old: new for new, old in enumerate(joints)}
    parents = tuple(-1 if data.parents[i] < 0 else remap[data.parents[i]] for i in joints)
    return MotionClip(
        name=Path(os.fspath(path)).stem,
        fps=frame_rate(data.frame_time),
        joint_names=tuple(data.names[i] for i in joints),
        parents=parents,
        positions=pos[:, joints],
        rotations=rots[:, joints],
        canonical=pos[:, canon_idx],
        source=str(path),
    )


class BvhSource(MotionSource):
    """BVH reader: hierarchy, channels in any order, End Sites; FK to joint positions (cm)."""

    name = "bvh"
    extensions = (".bvh",)

    class Params(StageParams):
        naming: Literal["auto", "cmu", "mixamo"] = pydantic.Field(
            "auto", description="Built-in joint-name table; 'auto' tries cmu, then mixamo.")
        joint_map: dict[str, str] | None = pydantic.Field(
            None, description="Canonical joint -> file joint name ('<joint>/end' for its End Site), "
            "overriding the built-in table for those joints.")
        cm_per_unit: float = pydantic.Field(
            1.0, gt=0, le=1e4, description="Centimetres per file length unit (1.0: the file is in cm).")
        position_channels: Literal["add", "replace"] = pydantic.Field(
            "add", description="Position channels add to the joint's OFFSET ('add') or replace "
            "it ('replace', absolute root positions); equal when that OFFSET is zero.")

        _known = pydantic.field_validator("joint_map")(check_joint_map_keys)

    def read(self, path) -> MotionClip:
        p = self.params
        return read_bvh(path, naming=p.naming, joint_map=p.joint_map, cm_per_unit=p.cm_per_unit,
                        position_channels=p.position_channels)

