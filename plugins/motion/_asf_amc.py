"""Acclaim ASF/AMC reader: the ``asf_amc`` MotionSource plugin (section 2.2).

ASF (skeleton): ``:units`` (``length`` L means one file unit is 1/L inch, ``angle deg|rad``),
``:root`` (``order``, ``axis``, ``position``, ``orientation``), ``:bonedata`` blocks
(``name``, ``direction`` (world axes, at rest), ``length``, ``axis ax ay az ORDER``, ``dof``,
``limits``) and ``:hierarchy``. AMC (motion): optional ``:FULLY-SPECIFIED``,
``:DEGREES``/``:RADIANS``, then for every frame its number and one line per bone with dofs.

Forward kinematics (the Acclaim convention used by CMU): with ``C`` the bone's ``axis``
rotation and ``M`` its dof rotation, both composed in the listed order (the first listed
axis is applied first, so ``axis 0 0 0 XYZ`` / ``dof rx ry rz`` give ``Rz @ Ry @ Rx``), the
bone's global rotation is ``G = G_parent @ C @ M @ C^T`` and it spans from its parent's end
to ``start + length * G @ direction``. The root sits at ``position`` plus its translation
dofs and turns by ``C_root @ M_root @ C_root^T`` (``C_root`` from ``orientation``, ``axis``).
``limits`` are read and kept but not enforced.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Mapping

import numpy as np
import pydantic

from recogpose_core import InputError, MotionClip, MotionSource, StageParams

from ._bvh import read_mocap_text
from ._kinematics import euler_matrix, forward_kinematics
from ._mapping import check_joint_map_keys, resolve_joint_map

__all__ = ["AsfAmcSource", "AsfSkeleton", "AsfBone", "parse_asf", "parse_amc", "read_asf_amc"]

_ROT_DOFS = ("rx", "ry", "rz")
_ROOT_CH = ("tx", "ty", "tz", "rx", "ry", "rz")


@dataclass(frozen=True)
class AsfBone:
    """One ASF bone.

    Attributes
    ----------
    name : str
    direction : ndarray of shape (3,), float64
        Unit direction at rest, world axes.
    length : float
        File units.
    axis : ndarray of shape (3,), float64
        Axis angles, radians.
    axis_order : str
        Lower-case order of ``axis`` (``"xyz"``).
    dof : tuple of str
        Rotation dofs in file order (``("rx", "rz")``).
    limits : ndarray of shape (len(dof), 2), float64
        As written (radians), not enforced.
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...]
    limits: np.ndarray


@dataclass(frozen=True)
class AsfSkeleton:
    """A parsed ASF file.

    Attributes
    ----------
    bones : tuple of AsfBone
        In hierarchy order (every parent before its children).
    parents : tuple of int
        Parent bone index, -1 for bones attached to the root.
    root_order : tuple of str
        Root channels in AMC order, lower case (``("tx", "ty", "tz", "rx", "ry", "rz")``).
    root_axis : str
        Order of ``orientation`` (``"xyz"``).
    root_position, root_orientation : ndarray of shape (3,), float64
        File units / radians.
    length_unit : float
        The ``:units length`` value L (1 file unit = 1/L inch).
    angle_unit : {"deg", "rad"}
    """

    bones: tuple[AsfBone, ...]
    parents: tuple[int, ...]
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    length_unit: float
    angle_unit: str

    def bone_index(self, name: str) -> int:
        for i, b in enumerate(self.bones):
            if b.name == name:
                return i
        raise KeyError(name)


def _order_matrix(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Acclaim order (first letter applied first): ``R_last @ ... @ R_first``. (F,K)->(F,3,3)."""
    return euler_matrix(np.asarray(angles_rad)[:, ::-1], order[::-1])


def _lines(text: str):
    """(line number, stripped text without comment) of the non-empty lines."""
    out = []
    for no, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if s:
            out.append((no, s))
    return out


def _floats(where, no, s, parts, n, expected):
    if len(parts) < n:
        raise InputError(f"{where}:{no}: expected {expected}, got {s!r}")
    try:
        return np.asarray([float(x) for x in parts[:n]], dtype=np.float64)
    except ValueError:
        raise InputError(f"{where}:{no}: expected {expected}, got {s!r}") from None


def _axis_order(where, no, s, tok):
    o = tok.lower()
    if sorted(o) != ["x", "y", "z"]:
        raise InputError(f"{where}:{no}: expected a rotation order like XYZ, got {s!r}")
    return o


def parse_asf(text: str, *, where: str = "<asf>") -> AsfSkeleton:
    """Parse ASF text; :class:`~recogpose_core.InputError` with the line number when malformed."""
    lines = _lines(text)
    length_unit, angle_unit = 1.0, "deg"
    root = {"order": _ROOT_CH, "axis": "xyz", "position": np.zeros(3), "orientation": np.zeros(3)}
    raw_bones: list[dict] = []
    hierarchy: list[tuple[int, str, list[str]]] = []
    section = None
    i = 0
    while i < len(lines):
        no, s = lines[i]
        parts = s.split()
        key = parts[0].lower()
        if key.startswith(":"):
            # :version, :name, :documentation and sections of other tools (:namespace, ...)
            # carry nothing the skeleton needs: their lines are skipped
            section = key
            i += 1
            continue
        if section == ":units":
            if key == "length":
                length_unit = float(_floats(where, no, s, parts[1:], 1, "'length L'")[0])
                if length_unit <= 0:
                    raise InputError(f"{where}:{no}: expected a positive length unit, got {s!r}")
            elif key == "angle":
                if len(parts) < 2 or parts[1].lower() not in ("deg", "rad"):
                    raise InputError(f"{where}:{no}: expected 'angle deg' or 'angle rad', got {s!r}")
                angle_unit = parts[1].lower()
        elif section == ":root":
            if key == "order":
                order = tuple(p.lower() for p in parts[1:])
                if not order or any(p not in _ROOT_CH for p in order) or len(set(order)) != len(order):
                    raise InputError(f"{where}:{no}: expected 'order' with distinct TX TY TZ RX RY RZ, got {s!r}")
                root["order"] = order
            elif key == "axis":
                if len(parts) < 2:
                    raise InputError(f"{where}:{no}: expected 'axis XYZ', got {s!r}")
                root["axis"] = _axis_order(where, no, s, parts[1])
            elif key in ("position", "orientation"):
                root[key] = _floats(where, no, s, parts[1:], 3, f"'{key} x y z'")
            else:
                raise InputError(f"{where}:{no}: expected order, axis, position or orientation in :root, got {s!r}")
        elif section == ":bonedata":
            if key != "begin":
                raise InputError(f"{where}:{no}: expected 'begin' of a bone, got {s!r}")
            bone = {"line": no, "dof": (), "limits": [], "axis": np.zeros(3), "axis_order": "xyz"}
            i += 1
            while True:
                if i >= len(lines):
                    raise InputError(f"{where}:{no}: bone has no 'end'")
                bno, bs = lines[i]
                bp = bs.split()
                bk = bp[0].lower()
                if bk == "end":
                    break
                if bk == "id":
                    pass
                elif bk == "name":
                    if len(bp) < 2:
                        raise InputError(f"{where}:{bno}: expected 'name bonename', got {bs!r}")
                    bone["name"] = bp[1]
                elif bk == "direction":
                    bone["direction"] = _floats(where, bno, bs, bp[1:], 3, "'direction x y z'")
                elif bk == "length":
                    bone["length"] = float(_floats(where, bno, bs, bp[1:], 1, "'length l'")[0])
                elif bk == "axis":
                    bone["axis"] = _floats(where, bno, bs, bp[1:], 3, "'axis ax ay az XYZ'")
                    if len(bp) < 5:
                        raise InputError(f"{where}:{bno}: expected 'axis ax ay az XYZ', got {bs!r}")
                    bone["axis_order"] = _axis_order(where, bno, bs, bp[4])
                elif bk == "dof":
                    dof = tuple(p.lower() for p in bp[1:])
                    bad = [d for d in dof if d not in _ROT_DOFS]
                    if bad:
                        raise InputError(
                            f"{where}:{bno}: only rotation dofs rx ry rz are supported, got {bs!r}")
                    if len(set(dof)) != len(dof):
                        raise InputError(f"{where}:{bno}: expected distinct dofs, got {bs!r}")
                    bone["dof"] = dof
                elif bk == "limits" or bk.startswith("("):
                    txt = bs[len("limits"):] if bk == "limits" else bs
                    nums = txt.replace("(", " ").replace(")", " ").split()
                    vals = []
                    for x in nums:
                        try:
                            vals.append(float(x))
                        except ValueError:
                            vals.append(np.inf if "inf" in x.lower() else np.nan)
                    if len(vals) != 2 or np.isnan(vals).any():
                        raise InputError(f"{where}:{bno}: expected '(min max)' limits, got {bs!r}")
                    bone["limits"].append(vals)
                elif bk in ("bodymass", "cofmass"):
                    pass
                else:
                    raise InputError(f"{where}:{bno}: unexpected {bp[0]!r} in a bone (id, name, direction, length, axis, dof, limits, end)")
                i += 1
            for req, exp in (("name", "'name bonename'"), ("direction", "'direction x y z'"), ("length", "'length l'")):
                if req not in bone:
                    raise InputError(f"{where}:{bno}: bone ending here has no {exp}")
            if bone["limits"] and len(bone["limits"]) != len(bone["dof"]):
                raise InputError(
                    f"{where}:{bno}: bone {bone['name']!r} has {len(bone['dof'])} dofs but "
                    f"{len(bone['limits'])} limits")
            raw_bones.append(bone)
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                pass
            else:
                hierarchy.append((no, parts[0], parts[1:]))
        elif section is None:
            raise InputError(f"{where}:{no}: expected an ASF section such as ':version', got {s!r}")
        # lines of the skipped sections fall through
        i += 1
    if not raw_bones:
        raise InputError(f"{where}: no bones (expected a :bonedata section with begin ... end blocks)")
    by_name = {}
    for b in raw_bones:
        if b["name"] in by_name or b["name"] == "root":
            raise InputError(f"{where}:{b['line']}: bone name {b['name']!r} used twice")
        by_name[b["name"]] = b
    children: dict[str, list[str]] = {}
    parent_of: dict[str, str] = {}
    for no, par, kids in hierarchy:
        if par != "root" and par not in by_name:
            raise InputError(f"{where}:{no}: unknown bone {par!r} in :hierarchy")
        for k in kids:
            if k not in by_name:
                raise InputError(f"{where}:{no}: unknown bone {k!r} in :hierarchy")
            if k in parent_of:
                raise InputError(f"{where}:{no}: bone {k!r} has two parents in :hierarchy")
            parent_of[k] = par
        children.setdefault(par, []).extend(kids)
    orphans = [n for n in by_name if n not in parent_of]
    if orphans:
        raise InputError(f"{where}: bones missing from :hierarchy: {', '.join(orphans)}")
    order: list[str] = []
    stack = list(reversed(children.get("root", [])))
    while stack:
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(children.get(n, [])))
    if len(order) != len(by_name):
        raise InputError(f"{where}: the :hierarchy does not connect every bone to the root (cycle?)")
    ang = np.pi / 180.0 if angle_unit == "deg" else 1.0
    bones, parents = [], []
    index = {n: k for k, n in enumerate(order)}
    for n in order:
        b = by_name[n]
        d = b["direction"]
        norm = np.linalg.norm(d)
        if norm == 0 and b["length"] != 0:
            raise InputError(f"{where}:{b['line']}: bone {n!r} has a zero direction")
        lim = np.asarray(b["limits"], dtype=np.float64).reshape(-1, 2) * ang
        bones.append(AsfBone(
            name=n, direction=d / norm if norm > 0 else d, length=float(b["length"]),
            axis=b["axis"] * ang, axis_order=b["axis_order"], dof=b["dof"], limits=lim,
        ))
        parents.append(-1 if parent_of[n] == "root" else index[parent_of[n]])
    return AsfSkeleton(
        bones=tuple(bones), parents=tuple(parents), root_order=tuple(root["order"]),
        root_axis=root["axis"], root_position=root["position"],
        root_orientation=root["orientation"] * ang, length_unit=length_unit, angle_unit=angle_unit,
    )


def parse_amc(text: str, skeleton: AsfSkeleton, *, where: str = "<amc>"):
    """Parse AMC text for a skeleton.

    Returns
    -------
    root : ndarray of shape (F, len(root_order)), float64
        Root values in ``root_order`` (translations in file units, angles in radians).
    dofs : list of ndarray of shape (F, len(bone.dof)), float64
        Per bone (skeleton order), radians.
    """
    lines = _lines(text)
    cols = {"root": (0, len(skeleton.root_order))}
    c = len(skeleton.root_order)
    for b in skeleton.bones:
        if b.dof:
            cols[b.name] = (c, len(b.dof))
            c += len(b.dof)
    n_cols = c
    angle_unit = skeleton.angle_unit
    rows: list[np.ndarray] = []
    seen: set[str] = set()
    frame_line = None
    last_num = None
    cur = None

    def close_frame():
        missing = [n for n in cols if n not in seen]
        if missing:
            raise InputError(f"{where}:{frame_line}: frame {last_num} has no values for {', '.join(missing)}")
        rows.append(cur)

    for no, s in lines:
        parts = s.split()
        if parts[0].startswith(":"):
            k = parts[0].upper()
            if k == ":DEGREES":
                angle_unit = "deg"
            elif k == ":RADIANS":
                angle_unit = "rad"
            continue
        if len(parts) == 1 and parts[0].isdigit():
            if cur is not None:
                close_frame()
            num = int(parts[0])
            if last_num is not None and num != last_num + 1:
                raise InputError(f"{where}:{no}: expected frame number {last_num + 1}, got {s!r}")
            last_num = num
            cur = np.full(n_cols, np.nan)
            seen = set()
            frame_line = no
            continue
        if cur is None:
            raise InputError(f"{where}:{no}: expected a frame number before the bone values, got {s!r}")
        name = parts[0]
        if name not in cols:
            if any(b.name == name for b in skeleton.bones):
                raise InputError(f"{where}:{no}: bone {name!r} has no dof in the ASF but values here")
            raise InputError(f"{where}:{no}: unknown bone {name!r} (not in the ASF)")
        c0, n = cols[name]
        if name in seen:
            raise InputError(f"{where}:{no}: {name!r} given twice in frame {last_num}")
        if len(parts) - 1 != n:
            raise InputError(f"{where}:{no}: expected {n} values for {name!r}, got {len(parts) - 1}")
        try:
            cur[c0:c0 + n] = [float(x) for x in parts[1:]]
        except ValueError:
            raise InputError(f"{where}:{no}: expected {n} numbers for {name!r}, got {s!r}") from None
        seen.add(name)
    if cur is None:
        raise InputError(f"{where}: no frames (expected a frame number followed by bone lines)")
    close_frame()
    m = np.asarray(rows)
    ang = np.pi / 180.0 if angle_unit == "deg" else 1.0
    root = m[:, :len(skeleton.root_order)].copy()
    for k, ch in enumerate(skeleton.root_order):
        if ch.startswith("r"):
            root[:, k] *= ang
    dofs = []
    for b in skeleton.bones:
        if b.dof:
            c0, n = cols[b.name]
            dofs.append(m[:, c0:c0 + n] * ang)
        else:
            dofs.append(np.zeros((m.shape[0], 0)))
    return root, dofs


def asf_forward_kinematics(skeleton: AsfSkeleton, root: np.ndarray, dofs: list[np.ndarray]):
    """Positions of every point and local rotations of every joint (file units).

    Returns
    -------
    names : list of str
        ``["root", bone..., "bone/end"...]``; a bone's point is its start.
    parents : list of int
    positions : ndarray of shape (F, 1 + 2 * nb, 3)
    local_rotations : ndarray of shape (F, 1 + nb, 3, 3)
        Root: global rotation; bone: ``C @ M @ C^T`` (relative to its parent).
    """
    f = root.shape[0]
    nb = len(skeleton.bones)
    names = ["root"] + [b.name for b in skeleton.bones] + [f"{b.name}/end" for b in skeleton.bones]
    parents = [-1] + [p + 1 if p >= 0 else 0 for p in skeleton.parents] + list(range(1, nb + 1))
    n = len(names)
    trans = np.zeros((f, n, 3))
    rots = np.broadcast_to(np.eye(3), (f, n, 3, 3)).copy()
    trans[:, 0] = skeleton.root_position
    rot_cols, rot_order = [], ""
    for k, ch in enumerate(skeleton.root_order):
        if ch.startswith("t"):
            trans[:, 0, "xyz".index(ch[1])] += root[:, k]
        else:
            rot_cols.append(k)
            rot_order += ch[1]
    c_root = _order_matrix(skeleton.root_orientation[None], skeleton.root_axis)[0]
    m_root = _order_matrix(root[:, rot_cols], rot_order) if rot_order else np.eye(3)[None]
    rots[:, 0] = c_root @ m_root @ c_root.T
    for i, b in enumerate(skeleton.bones):
        p = skeleton.parents[i]
        if p >= 0:
            pb = skeleton.bones[p]
            trans[:, 1 + i] = pb.length * pb.direction
        trans[:, 1 + nb + i] = b.length * b.direction
        if b.dof:
            c = _order_matrix(b.axis[None], b.axis_order)[0]
            m = _order_matrix(dofs[i], "".join(d[1] for d in b.dof))
            rots[:, 1 + i] = c @ m @ c.T
    pos, _ = forward_kinematics(parents, trans, rots)
    return names, parents, pos, rots[:, : 1 + nb]


def find_asf(amc_path) -> Path:
    """The ASF of an AMC file: ``<stem>.asf``, else ``<subject>.asf`` (the part of the
    stem before ``_``, CMU style ``07_01.amc`` -> ``07.asf``), else the only ``.asf`` in the
    folder."""
    p = Path(os.fspath(amc_path))
    cands = [p.with_suffix(".asf"), p.with_name(p.stem.split("_")[0] + ".asf")]
    for c in cands:
        if c.is_file():
            return c
    found = sorted(p.parent.glob("*.asf"))
    if len(found) == 1:
        return found[0]
    raise InputError(
        f"{p}: no ASF skeleton found for this AMC (looked for {cands[0].name}, {cands[1].name} "
        f"and a single .asf in {p.parent}); pass the skeleton with the 'asf' param")


def read_asf_amc(
    path,
    *,
    asf=None,
    fps: float = 120.0,
    naming: str = "auto",
    joint_map: Mapping[str, str] | None = None,
    cm_per_unit: float | None = None,
) -> MotionClip:
    """Read an AMC motion (with its ASF) or an ASF alone (one frame, the rest pose).

    Parameters
    ----------
    path : str or os.PathLike
        ``.amc`` or ``.asf`` file.
    asf : str or os.PathLike, optional
        Skeleton of an AMC (default: found by :func:`find_asf`).
    fps : float
        Frame rate (AMC files do not store it; CMU captures at 120 Hz).
    naming, joint_map :
        Canonical joint mapping (see ``docs/motion.md``); the point of a bone is its start,
        ``"<bone>/end"`` its end, ``"root"`` the root.
    cm_per_unit : float, optional
        Centimetres per file unit; default ``2.54 / L`` from ``:units length L``.

    Returns
    -------
    MotionClip
        Joints ``root`` and every bone, positions (F, J, 3) and canonical (F, 20, 3) in cm.
    """
    text, p = read_mocap_text(path)
    if p.suffix.lower() == ".asf":
        asf_text, asf_path, amc_text = text, p, None
    else:
        asf_path = Path(os.fspath(asf)) if asf is not None else find_asf(p)
        asf_text, asf_path = read_mocap_text(asf_path)
        amc_text = text
    skel = parse_asf(asf_text, where=asf_path.name)
    if amc_text is None:
        root = np.zeros((1, len(skel.root_order)))
        dofs = [np.zeros((1, len(b.dof))) for b in skel.bones]
    else:
        root, dofs = parse_amc(amc_text, skel, where=p.name)
    names, parents, pos, rots = asf_forward_kinematics(skel, root, dofs)
    scale = 2.54 / skel.length_unit if cm_per_unit is None else float(cm_per_unit)
    pos = pos * scale
    canon = resolve_joint_map(names, naming=naming, joint_map=joint_map, where=p.name)
    nj = 1 + len(skel.bones)
    return MotionClip(
        name=p.stem,
        fps=float(fps),
        joint_names=tuple(names[:nj]),
        parents=tuple(parents[:nj]),
        positions=pos[:, :nj],
        rotations=rots,
        canonical=pos[:, canon],
        source=str(p) if amc_text is None else f"{p} (skeleton {asf_path})",
    )


class AsfAmcSource(MotionSource):
    """Acclaim ASF/AMC reader (CMU format): skeleton, motion, FK to joint positions (cm)."""

    name = "asf_amc"
    extensions = (".asf", ".amc")

    class Params(StageParams):
        asf: str | None = pydantic.Field(
            None, description="ASF skeleton of the AMC file; default: <stem>.asf, <subject>.asf "
            "or the only .asf next to it.")
        fps: float = pydantic.Field(120.0, ge=1, le=10_000, description="Frame rate of the AMC (CMU: 120 Hz).")
        naming: Literal["auto", "cmu", "mixamo"] = pydantic.Field(
            "auto", description="Built-in joint-name table; 'auto' tries cmu, then mixamo.")
        joint_map: dict[str, str] | None = pydantic.Field(
            None, description="Canonical joint -> bone point ('bone' = its start, 'bone/end', 'root').")
        cm_per_unit: float | None = pydantic.Field(
            None, gt=0, le=1e4, description="Centimetres per file unit; default 2.54 / (:units length).")

        _known = pydantic.field_validator("joint_map")(check_joint_map_keys)

    def read(self, path) -> MotionClip:
        p = self.params
        return read_asf_amc(path, asf=p.asf, fps=p.fps, naming=p.naming, joint_map=p.joint_map,
                            cm_per_unit=p.cm_per_unit)
