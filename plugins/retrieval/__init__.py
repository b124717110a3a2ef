"""Built-in retrievers (sections 2.3 and 3.5): ``rank_fusion`` (default), ``local``, ``global``, ``ann``."""

from recogpose_core.hookspecs import hookimpl

from ._ann import AnnRetriever
from ._global import GlobalRetriever
from ._local import LocalRetriever
from ._rank_fusion import RankFusion, prune

__all__ = ["RankFusion", "LocalRetriever", "GlobalRetriever", "AnnRetriever", "prune", "register_stage_classes"]


@hookimpl
def register_stage_classes():
    return [RankFusion, LocalRetriever, GlobalRetriever, AnnRetriever]
