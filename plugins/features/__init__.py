"""Built-in retrieval features (section 2.3): turning angle (eq 8), half-chamfer (eq 9) and
the flow engineer's flow moments (eq 10-11)."""

from importlib.util import find_spec

from recogpose_core.hookspecs import hookimpl

from ._chamfer import HalfChamfer
from ._turning import TurningAngle

if find_spec(f"{__name__}._flow_moments") is not None:  # the flow engineer's module
    from ._flow_moments import FlowMoments
else:  # pragma: no cover - only before that module lands
    FlowMoments = None

__all__ = ["TurningAngle", "HalfChamfer", "FlowMoments", "register_stage_classes"]


@hookimpl
def register_stage_classes():
    classes = [TurningAngle, HalfChamfer]
    if FlowMoments is not None:
        classes.append(FlowMoments)
    return classes
