"""Synthetic evaluation clips with exact ground truth (section 3 of the paper).

HumanEva cannot be obtained here, so the benchmark is built from real CMU motion, a real
background plate and a synthetic, clothed actor that is *not* the library's body model.
See docs/evaluation.md and docs/formats.md.
"""

from ._camera import Camera, camera_yaw_deg, look_at_camera
from ._gt import GroundTruth, load_ground_truth
from ._person import ACTOR_PART_NAMES
from ._spec import SynthSpec
from ._suite import SUITE, SUITE_MANIFEST, SuiteEntry, library_clips_for, suite_entry, write_suite_manifest
from ._synthesize import ACTOR_REVISION, SynthResult, default_background_path, synthesize_background, synthesize_clip

__all__ = [
    "SynthSpec", "SynthResult", "synthesize_clip", "synthesize_background", "ACTOR_REVISION", "GroundTruth", "load_ground_truth",
    "SUITE", "SUITE_MANIFEST", "SuiteEntry", "suite_entry", "library_clips_for", "write_suite_manifest",
    "Camera", "look_at_camera", "camera_yaw_deg", "ACTOR_PART_NAMES", "default_background_path",
]
