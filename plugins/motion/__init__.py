"""Built-in motion plugins: the ``bvh`` and ``asf_amc`` MotionSource readers."""

from recogpose_core.hookspecs import hookimpl

from ._bvh import BvhSource

__all__ = ["BvhSource", "register_stage_classes"]


@hookimpl
def register_stage_classes():
    return [BvhSource]
