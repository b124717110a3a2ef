"""The benchmark suite: fixed synthetic test clips with leave-one-clip-out libraries.

Every entry renders part of one bundled CMU clip; its library is built from the *other*
nine bundled clips, so no test motion is in its own library (the paper's HumanEva setting:
test subjects and trials are not in the training data). Walking and running, eight camera
headings relative to the walking direction, camera distances 3.5-5.5 m, circular paths
turning left and right, and camera yaws all around the circle (which the Figure 3
correction of the 3D error must undo). Regenerate with ``recogpose synth --suite OUT``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._data import list_bundled_clips
from .._outdir import write_bytes_atomic
from ._spec import SynthSpec

__all__ = ["SuiteEntry", "SUITE", "suite_entry", "library_clips_for", "write_suite_manifest", "SUITE_MANIFEST"]

SUITE_MANIFEST = "suite.json"


@dataclass(frozen=True)
class SuiteEntry:
    """One test clip of the suite.

    Attributes
    ----------
    name : str
        Folder name of the clip in the suite directory.
    clip : str
        The motion, ``"bundled:<name>"``.
    spec : SynthSpec
    library_clips : tuple of str
        Clips the library for this test clip is built from (all bundled clips but its own).
    """

    name: str
    clip: str
    spec: SynthSpec
    library_clips: tuple[str, ...]

    def __post_init__(self):
        own = self.clip.split(":", 1)[-1]
        if any(c.split(":", 1)[-1] == own for c in self.library_clips):
            raise ValueError(f"suite entry {self.name!r}: its library must not contain its own clip {own!r}")

    def library_config_toml(self, *, preset: str = "howe2008") -> str:
        """A pipeline config extending ``preset`` whose ``[library]`` uses :attr:`library_clips`."""
        clips = ", ".join(f'"{c}"' for c in self.library_clips)
        return (f"# leave-one-clip-out library for suite clip {self.name} (test motion {self.clip})\n"
                f'extends = "{preset}"\n\n[library]\nclips = [{clips}]\n')


# the ten bundled clips: fixed here so the suite does not change if files are added
_BUNDLED = tuple(f"bundled:{k}_{i:02d}" for k in ("walk", "run") for i in range(1, 6))


def library_clips_for(clip: str) -> tuple[str, ...]:
    """All bundled clips except ``clip`` (leave-one-clip-out)."""
    if clip not in _BUNDLED:
        raise ValueError(f"{clip!r} is not one of the bundled clips {', '.join(_BUNDLED)}")
    return tuple(c for c in _BUNDLED if c != clip)


def _entry(i: int, clip: str, **spec: Any) -> SuiteEntry:
    h = int(spec["heading_deg"]) % 360
    name = f"{clip.split(':', 1)[1]}_h{h:03d}"
    return SuiteEntry(name=name, clip=clip, spec=SynthSpec(seed=1000 + i, **spec), library_clips=library_clips_for(clip))


SUITE: tuple[SuiteEntry, ...] = (
    # walking, 2 s (120 frames at 60 Hz); heading = initial direction relative to the camera
    _entry(0, "bundled:walk_01", duration_s=2.0, heading_deg=0.0, camera_yaw_deg=30.0, distance_m=4.5,
           turn_radius_m=2.5, turn="left"),
    _entry(1, "bundled:walk_02", duration_s=2.0, start_s=1.0, heading_deg=90.0, camera_yaw_deg=-60.0,
           distance_m=5.0, turn_radius_m=3.0, turn="right"),
    _entry(2, "bundled:walk_03", duration_s=2.0, start_s=0.5, heading_deg=180.0, camera_yaw_deg=150.0,
           distance_m=4.5, turn_radius_m=2.5, turn="left"),
    _entry(3, "bundled:walk_04", duration_s=2.0, heading_deg=-90.0, camera_yaw_deg=100.0, distance_m=5.5,
           turn_radius_m=2.0, turn="left"),
    _entry(4, "bundled:walk_05", duration_s=2.0, heading_deg=45.0, camera_yaw_deg=-135.0, distance_m=5.0,
           turn_radius_m=None),
    # running: the whole clip (1.25-1.4 s)
    _entry(5, "bundled:run_01", duration_s=None, heading_deg=150.0, camera_yaw_deg=0.0, distance_m=5.5,
           turn_radius_m=1.5, turn="right", focal_px=760.0, pan_deg=0.0),
    _entry(6, "bundled:run_03", duration_s=None, heading_deg=-30.0, camera_yaw_deg=75.0, distance_m=5.5,
           turn_radius_m=1.5, turn="left"),
    _entry(7, "bundled:run_05", duration_s=None, heading_deg=-150.0, camera_yaw_deg=-20.0, distance_m=5.5,
           turn_radius_m=2.5, turn="right"),
)
"""The benchmark suite (8 clips, about 800 frames at 656x490 in total)."""


def suite_entry(name: str) -> SuiteEntry:
    """The suite entry called ``name`` (ValueError listing the names otherwise)."""
    for e in SUITE:
        if e.name == name:
            return e
    raise ValueError(f"no suite entry {name!r}; entries: {', '.join(e.name for e in SUITE)}")


def write_suite_manifest(out_dir, entries, results) -> Path:
    """Write ``suite.json``: every entry's folder, motion, library clips and resolved spec.

    Parameters
    ----------
    out_dir : path
    entries : sequence of SuiteEntry
    results : sequence of SynthResult
        In the order of ``entries``.
    """
    out = Path(out_dir)
    doc = {
        "format": "recogpose-synth-suite",
        "version": 1,
        "bundled_clips": list(list_bundled_clips(source="bvh")),
        "entries": [
            {"name": e.name, "directory": e.name, "clip": e.clip, "library_clips": list(e.library_clips),
             "library_config": f"{e.name}/library.toml", "n_frames": r.n_frames,
             "n_frames_clipped": r.n_frames_clipped, "spec": r.spec.model_dump(mode="json")}
            for e, r in zip(entries, results)
        ],
    }
    path = out / SUITE_MANIFEST
    write_bytes_atomic(path, json.dumps(doc, indent=1).encode("utf-8"))
    return path
