"""recogpose core: stage interfaces, data types, pose math, body model, library format.

Nothing here imports the plugins or the registry (docs/writing-plugins.md).
"""

from ._body import PART_JOINTS, PART_NAMES, BodyModel, BodyModelParams, EndCap, MassProperties, PartShape, mesh_mass_properties, neutral_pose
from ._partflow import part_flow, rigid_point_flow
from ._gl import import_pyrender, release_offscreen_renderer
from ._boundary import CHAIN_STEPS, chain_code, chain_to_contour, extract_boundary, largest_component, resample_closed
from ._library import LIBRARY_FORMAT, LIBRARY_FORMAT_VERSION, PoseLibrary, finalize_library, library_array_specs, write_library
from ._library_build import ClipSelection, build_library, predecessor_in_body_frame, select_clip_poses
from ._executor import DaskExecutor, Executor, LocalExecutor, make_executor
from ._ranking import competition_ranks, rank_sum_scores, rank_sum_top, top_k
from ._registration import BoundaryField, ChamferRegistration, boundary_field, register_chamfer, symmetric_chamfer
from ._errors import ConfigError, InputError, LibraryError, NotBuiltError, PluginError, RecogposeError, RecogposeWarning
from ._data import ASF_AMC_DIR, BUNDLED_SOURCES, MOCAP_DIR, bundled_clip_path, list_bundled_clips
from ._pose import (
    CM_PER_UNIT,
    DEFAULT_SKELETON,
    STANDARD_SKELETONS,
    StandardSkeleton,
    STANDARD_BONE_LENGTHS,
    STANDARD_HEIGHT_UNITS,
    STANDARD_REST_POSE,
    TORSO_UNITS,
    NeighbourLists,
    cm_per_unit,
    denormalize_pose,
    mirror_body,
    mirror_los_view,
    neighbour_lists,
    normalize_pose,
    set_bone_lengths,
    standard_skeleton,
    pairwise_pose_distance,
    pose_distance,
    resample_clip,
    select_library_poses,
    skeletal_height,
)
from ._geometry import mirror_los, project_orthographic, rotation_y, to_camera, wrap_degrees
from ._moments import DEFAULT_ORDERS, all_orders, flow_distance, flow_moments, grid_points, moment_names, silhouette_scale
from ._skeleton import (
    CANONICAL_JOINTS,
    CANONICAL_PARENTS,
    HUMANEVA_INDEX,
    HUMANEVA_JOINTS,
    LEFT_RIGHT_SWAP,
    joint_index,
)
from ._stages import (
    STAGE_BASES,
    STAGE_KINDS,
    Chainer,
    Feature,
    FlowEstimator,
    LibraryRenderer,
    MotionSource,
    Retriever,
    Segmenter,
    Smoother,
    Stage,
    StageParams,
    format_validation_error,
)
from ._metrics import EvaluationResult, evaluate
from ._trackio import TRACK_FORMAT, TRACK_VERSION, read_track, write_track
from ._video import VideoInfo, VideoWriter, is_grayscale, read_video, video_info, write_image
from ._types import (
    Boundary,
    CandidatePool,
    Flow,
    Frame,
    Mask,
    MotionClip,
    Observation,
    PoseTrack,
    RenderedView,
    check_array,
)

__all__ = [
    "competition_ranks", "rank_sum_scores", "rank_sum_top", "top_k",
    "BoundaryField", "ChamferRegistration", "boundary_field", "register_chamfer", "symmetric_chamfer",
    "LIBRARY_FORMAT", "LIBRARY_FORMAT_VERSION", "PoseLibrary", "write_library", "finalize_library", "library_array_specs",
    "build_library", "ClipSelection", "select_clip_poses", "predecessor_in_body_frame",
    "Executor", "LocalExecutor", "DaskExecutor", "make_executor",
    "MOCAP_DIR", "ASF_AMC_DIR", "BUNDLED_SOURCES", "bundled_clip_path", "list_bundled_clips",
    "TORSO_UNITS", "StandardSkeleton", "STANDARD_SKELETONS", "DEFAULT_SKELETON", "standard_skeleton",
    "set_bone_lengths", "STANDARD_BONE_LENGTHS", "STANDARD_REST_POSE", "STANDARD_HEIGHT_UNITS", "CM_PER_UNIT",
    "normalize_pose", "denormalize_pose", "pose_distance", "pairwise_pose_distance",
    "select_library_poses", "NeighbourLists", "neighbour_lists", "resample_clip",
    "skeletal_height", "cm_per_unit", "mirror_body", "mirror_los_view",
    "BodyModel", "BodyModelParams", "EndCap", "PartShape", "MassProperties", "PART_NAMES", "PART_JOINTS",
    "mesh_mass_properties", "neutral_pose", "part_flow", "rigid_point_flow",
    "import_pyrender", "release_offscreen_renderer",
    "CHAIN_STEPS", "extract_boundary", "largest_component", "chain_code", "chain_to_contour", "resample_closed",
    "RecogposeError", "RecogposeWarning", "ConfigError", "PluginError", "InputError", "LibraryError", "NotBuiltError",
    "rotation_y", "to_camera", "project_orthographic", "mirror_los", "wrap_degrees",
    "CANONICAL_JOINTS", "CANONICAL_PARENTS", "HUMANEVA_JOINTS", "HUMANEVA_INDEX", "LEFT_RIGHT_SWAP",
    "joint_index",
    "Stage", "StageParams", "STAGE_BASES", "STAGE_KINDS", "format_validation_error",
    "MotionSource", "LibraryRenderer", "Segmenter", "FlowEstimator", "Feature", "Retriever",
    "Chainer", "Smoother",
    "Frame", "Mask", "Flow", "Boundary", "Observation", "CandidatePool", "PoseTrack",
    "MotionClip", "RenderedView", "check_array",
    "flow_moments", "flow_distance", "grid_points", "all_orders", "moment_names", "silhouette_scale",
    "DEFAULT_ORDERS",
    "TRACK_FORMAT", "TRACK_VERSION", "read_track", "write_track", "EvaluationResult", "evaluate",
    "VideoInfo", "VideoWriter", "is_grayscale", "read_video", "video_info", "write_image",
]
