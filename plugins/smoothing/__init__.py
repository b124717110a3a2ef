"""Built-in smoothing plugins: ``lowpass`` (default, section 2.4) and ``none`` (ablation)."""

from recogpose_core.hookspecs import hookimpl

from ._lowpass import BONES, LowPassParams, LowPassSmoother, lowpass_filter, valid_runs
from ._none import NoSmoother

__all__ = [
    "LowPassSmoother", "LowPassParams", "BONES", "lowpass_filter", "valid_runs",
    "NoSmoother",
    "register_stage_classes",
]


@hookimpl
def register_stage_classes():
    return [LowPassSmoother, NoSmoother]
