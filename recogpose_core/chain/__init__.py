"""Building blocks of temporal chaining (section 2.4) for any chainer: the second-order Viterbi,
the momentum and flow terms (eq 12-15), the forward-travel prior, BLAS thread limits
(docs/chaining.md)."""

from .. import _blas, _motion_terms, _travel, _viterbi
from .._api import reexport

__all__ = reexport(globals(), _viterbi, _motion_terms, _travel, _blas)
