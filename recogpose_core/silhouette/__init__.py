"""Silhouettes: boundaries and chain codes (eq 8), chamfer registration (eq 9), flow moments
(eq 10-11) and rank fusion (section 2.3)."""

from .. import _boundary, _moments, _ranking, _registration
from .._api import reexport

__all__ = reexport(globals(), _boundary, _registration, _moments, _ranking)
