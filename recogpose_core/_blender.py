"""Import a BVH into Blender headless (``blender -b``) and read back what a user would see.

Used by the integration test and ``benchmarks/bench_output.py`` to check ``track.bvh`` in the
real client: Blender's own importer (``bpy.ops.import_anim.bvh``, default axes: BVH y up
becomes Blender z up, BVH +z becomes Blender -y), then every frame's pose-bone heads in world
coordinates (metres: imported with ``global_scale=0.01``).

Debian's Blender 3.4 importer opens the file with ``open(path, 'rU')``, a mode Python 3.11
refuses (``ValueError: invalid mode: 'rU'``). The script run inside Blender shadows ``open``
in the importer's module only (``io_anim_bvh.import_bvh.open``) with one that drops the
``U``; Blender itself is not changed, and importers that do not use ``'rU'`` are unaffected.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["BLENDER_SCRIPT", "BlenderImport", "find_blender", "blender_import_bvh"]

BLENDER_SCRIPT = r'''
import builtins, json, sys
import bpy
import io_anim_bvh.import_bvh as _ib

def _open(file, mode="r", *args, **kwargs):  # Blender 3.4 opens BVH files with 'rU' (refused by Python 3.11)
    return builtins.open(file, mode.replace("U", ""), *args, **kwargs)

_ib.open = _open
bvh, out = sys.argv[sys.argv.index("--") + 1:][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
res = bpy.ops.import_anim.bvh(filepath=bvh, global_scale=0.01, update_scene_fps=True, update_scene_duration=True)
arms = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"]
scene = bpy.context.scene
arm = arms[0]
bones = list(arm.pose.bones)
first, last = (int(round(x)) for x in arm.animation_data.action.frame_range)
heads = []
for f in range(first, last + 1):
    scene.frame_set(f)
    heads.append([list(arm.matrix_world @ b.head) for b in bones])
rest_tails = [list(arm.matrix_world @ b.bone.tail_local) for b in bones]
rest_heads = [list(arm.matrix_world @ b.bone.head_local) for b in bones]
doc = {"result": sorted(res), "n_armatures": len(arms), "names": [b.name for b in bones],
       "parents": [b.parent.name if b.parent else None for b in bones],
       "flipped": [bpy.utils.flip_name(b.name) for b in bones],
       "fps": scene.render.fps / scene.render.fps_base, "frame_start": first, "frame_end": last,
       "heads": heads, "rest_heads": rest_heads, "rest_tails": rest_tails, "blender": bpy.app.version_string}
with builtins.open(out, "w") as fh:
    json.dump(doc, fh)
'''
"""The script Blender runs (``blender -b --python SCRIPT -- BVH OUT.json``)."""


@dataclass(frozen=True)
class BlenderImport:
    """What Blender made of a BVH file.

    Attributes
    ----------
    names, parents : tuple of str
        Bone names and each bone's parent (None for the root), in Blender's order.
    flipped : tuple of str
        ``bpy.utils.flip_name`` of each name (its left/right counterpart as Blender's
        mirroring tools see it).
    fps : float
        The scene's frame rate after the import.
    heads : ndarray (F, B, 3)
        Every frame's pose-bone heads, world metres (Blender axes: z up).
    rest_heads, rest_tails : ndarray (B, 3)
        The rest pose's bones, world metres.
    version : str
        Blender's version.
    """

    names: tuple[str, ...]
    parents: tuple[str | None, ...]
    flipped: tuple[str, ...]
    fps: float
    heads: np.ndarray
    rest_heads: np.ndarray
    rest_tails: np.ndarray
    version: str

    def joint(self, name: str) -> np.ndarray:
        """Head of bone ``name`` over the frames, (F, 3) metres."""
        return self.heads[:, self.names.index(name)]


def find_blender() -> str | None:
    """The Blender executable: ``$RECOGPOSE_BLENDER`` or ``blender`` on the PATH; None without one."""
    env = os.environ.get("RECOGPOSE_BLENDER")
    if env:
        return env if Path(env).is_file() else None
    return shutil.which("blender")


def blender_import_bvh(bvh_path, *, blender: str | None = None, timeout: float = 600.0) -> BlenderImport:
    """Import ``bvh_path`` with Blender's BVH importer, headless, and read the armature back.

    Parameters
    ----------
    bvh_path : path
    blender : str, optional, keyword-only
        Executable (default :func:`find_blender`).
    timeout : float, keyword-only
        Seconds before giving up.

    Raises
    ------
    FileNotFoundError
        No Blender.
    RuntimeError
        Blender failed or made no armature (the message has the end of its output).
    """
    exe = blender or find_blender()
    if exe is None:
        raise FileNotFoundError("Blender not found (install Debian's `blender` or set RECOGPOSE_BLENDER)")
    with tempfile.TemporaryDirectory(prefix="recogpose-blender-") as tmp:
        script, out = Path(tmp) / "import_bvh.py", Path(tmp) / "out.json"
        script.write_text(BLENDER_SCRIPT, encoding="utf-8")
        proc = subprocess.run([exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(script),
                               "--", str(Path(bvh_path).resolve()), str(out)],
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0 or not out.is_file():
            tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
            raise RuntimeError(f"Blender could not import {bvh_path} (exit {proc.returncode}):\n{tail}")
        doc = json.loads(out.read_text(encoding="utf-8"))
    if doc["n_armatures"] != 1 or "FINISHED" not in doc["result"]:
        raise RuntimeError(f"Blender's BVH import of {bvh_path} gave {doc['n_armatures']} armatures ({doc['result']})")
    return BlenderImport(names=tuple(doc["names"]), parents=tuple(doc["parents"]), flipped=tuple(doc["flipped"]),
                         fps=float(doc["fps"]), heads=np.asarray(doc["heads"], np.float64),
                         rest_heads=np.asarray(doc["rest_heads"], np.float64),
                         rest_tails=np.asarray(doc["rest_tails"], np.float64), version=str(doc["blender"]))
