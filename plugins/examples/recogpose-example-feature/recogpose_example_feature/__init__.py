"""recogpose-example-feature: a third-party recogpose plugin offering the ``hu_moments`` Feature.

This module is the entry point (group ``recogpose.plugins``); recogpose calls its
``register_stage_classes`` hook.
"""

from recogpose_core.hookspecs import hookimpl

from ._hu import HuMoments, hu_descriptor

__all__ = ["HuMoments", "hu_descriptor", "register_stage_classes"]


@hookimpl
def register_stage_classes():
    """The stage classes this distribution offers."""
    return [HuMoments]
