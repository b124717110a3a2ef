"""The stage API: base classes, the slot table, the data passed between stages, errors.

A plugin needs only this topic (docs/writing-plugins.md).
"""

from .. import _errors, _stages, _types, _validation
from .._api import reexport

__all__ = reexport(globals(), _stages, _types, _errors, _validation)
