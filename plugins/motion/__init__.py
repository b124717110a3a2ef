"""Built-in motion plugins: the ``bvh`` and ``asf_amc`` MotionSource readers."""

from recogpose_core.hookspecs import hookimpl

from ._asf_amc import AsfAmcSource
from ._bvh import BvhSource
from ._mapping import CMU_JOINT_MAP, JOINT_MAPS, MIXAMO_JOINT_MAP

__all__ = ["BvhSource", "AsfAmcSource", "CMU_JOINT_MAP", "MIXAMO_JOINT_MAP", "JOINT_MAPS",
           "register_stage_classes"]


@hookimpl
def register_stage_classes():
    return [BvhSource, AsfAmcSource]
