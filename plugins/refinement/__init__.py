"""Built-in refiners: ``none`` (default, the paper's) and ``silhouette_fit`` (limbs fitted to the silhouette)."""

from recogpose_core.hookspecs import hookimpl

from ._none import NoRefiner
from ._silhouette_fit import SilhouetteFit, SilhouetteFitParams, SilhouetteSample, fit_limbs, sample_silhouette

__all__ = ["NoRefiner", "SilhouetteFit", "SilhouetteFitParams", "SilhouetteSample", "fit_limbs", "sample_silhouette",
           "register_stage_classes"]


@hookimpl
def register_stage_classes():
    return [NoRefiner, SilhouetteFit]
