"""``threshold``: Delta > Delta_FG without the graph cut (ablation of eq 6)."""

from __future__ import annotations

import numpy as np

from ._howe_graphcut import DeviationParams, DeviationSegmenter, FittedHSV

__all__ = ["DeltaThreshold"]


class DeltaThreshold(DeviationSegmenter):
    """Threshold of the scaled deviation, Delta > Delta_FG (eq 1-5, no graph cut; ablation)."""

    name = "threshold"
    Params = DeviationParams

    def _mask_codes(self, model: FittedHSV, codes: np.ndarray) -> np.ndarray:
        return self._deviation_codes(model, codes) > self.params.delta_fg
