"""Built-in flow plugins: ``krause`` (default, a stand-in for Krause's fast flow), ``dis``,
``farneback``. All follow the ``recogpose_core.Flow`` convention (field on the later
frame's grid) and compute only in a box around the ROI when one is given (docs/flow.md)."""

from recogpose_core.hookspecs import hookimpl

from ._dis import DISFlow, DISParams
from ._farneback import FarnebackFlow, FarnebackParams
from ._krause import KrauseFlow, KrauseParams, block_matching_flow

__all__ = [
    "KrauseFlow", "KrauseParams", "block_matching_flow",
    "DISFlow", "DISParams",
    "FarnebackFlow", "FarnebackParams",
    "register_stage_classes",
]


@hookimpl
def register_stage_classes():
    return [KrauseFlow, DISFlow, FarnebackFlow]
