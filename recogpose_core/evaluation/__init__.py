"""Error measures of section 3.1 and their reports (docs/evaluation.md)."""

from .. import _metrics
from .._api import reexport

__all__ = reexport(globals(), _metrics)
