"""Silhouettes: boundaries and chain codes (eq 8), the person followed among the blobs, chamfer registration (eq 9), flow moments
(eq 10-11) and rank fusion (section 2.3)."""

from .. import _boundary, _moments, _ranking, _registration, _target
from .._api import reexport

__all__ = reexport(globals(), _boundary, _target, _registration, _moments, _ranking)
