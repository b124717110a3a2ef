"""Built-in segmentation plugins (Segmenter stage kind).

- ``howe_graphcut`` (default): robust per-pixel HSV Gaussian background model, scaled
  deviations eq 1-5, graph cut eq 6 (section 2.1 of Howe 2008).
- ``threshold``: Delta > Delta_FG without the graph cut (ablation).
- ``mog2``, ``knn``: OpenCV's background subtractors, trained on the same first frames.

Also exported for benchmarks and tests: the background model and deviation functions and
the mask accuracy measures of :mod:`._measures`.
"""

from recogpose_core.hookspecs import hookimpl

from ._background import (
    MIN_MODEL_FRAMES,
    DeviationTerms,
    HSVBackgroundModel,
    codes_to_unit,
    fit_background_model,
    hsv_codes,
    scaled_deviation,
    trimmed_stats,
    trimmed_variance_factor,
)
from ._graphcut import graph_cut, graph_cut_full, neighbour_weights
from ._howe_graphcut import DeviationParams, HoweGraphCut, HoweParams
from ._measures import MaskErrors, boundary_length, mask_errors
from ._opencv_bg import KNNSegmenter, MOG2Segmenter
from ._threshold import DeltaThreshold

__all__ = [
    "HoweGraphCut", "HoweParams", "DeviationParams", "DeltaThreshold", "MOG2Segmenter", "KNNSegmenter",
    "MIN_MODEL_FRAMES", "HSVBackgroundModel", "hsv_codes", "codes_to_unit", "fit_background_model",
    "scaled_deviation", "DeviationTerms", "trimmed_stats", "trimmed_variance_factor",
    "graph_cut", "graph_cut_full", "neighbour_weights",
    "MaskErrors", "mask_errors", "boundary_length",
    "register_stage_classes",
]


@hookimpl
def register_stage_classes():
    return [HoweGraphCut, DeltaThreshold, MOG2Segmenter, KNNSegmenter]
