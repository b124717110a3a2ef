"""recogpose core: stage interfaces, data types, pose math, body model, library format.

The API is grouped by topic, one subpackage each, and every name is also here:

============================  ==============================================================
``recogpose_core.stages``     stage base classes, ``STAGE_SLOTS``, the data types, errors
``recogpose_core.body``       joints, pose math and units, body model, geometry, part flow
``recogpose_core.silhouette`` boundaries, chamfer registration, flow moments, rank fusion
``recogpose_core.library``    the pose library format, its manifest and its build
``recogpose_core.chain``      second-order Viterbi, momentum/flow terms, travel prior
``recogpose_core.pipeline``   ``track_frames``, track files, BVH, overlays, the viewer
``recogpose_core.io``         videos, safe files and output folders
``recogpose_core.evaluation`` the error measures of section 3.1
``recogpose_core.parallel``   executors (local processes, Dask)
``recogpose_core.synth``      synthetic evaluation clips with exact ground truth
============================  ==============================================================

Nothing here imports the plugins or the registry; code outside the core imports these
names, never a private ``recogpose_core._module`` (a test checks it; docs/architecture.md).
"""

from . import body, chain, evaluation, io, library, parallel, pipeline, silhouette, stages
from ._api import reexport

__all__ = reexport(globals(), stages, body, silhouette, library, chain, pipeline, io, evaluation, parallel)
