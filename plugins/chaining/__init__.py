"""Built-in chainers: ``momentum_viterbi`` (eq 12-15, section 2.4)."""

from recogpose_core.hookspecs import hookimpl

from ._momentum_viterbi import FlowSamples, MomentumViterbi
from ._swaps import leg_swap

__all__ = ["MomentumViterbi", "FlowSamples", "leg_swap"]


@hookimpl
def register_stage_classes():
    return [MomentumViterbi]
