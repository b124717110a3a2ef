"""Poses and the body: joints, pose math and units (torso = 40 units), the rendered body model,
camera geometry, part flow, a subject's proportions (docs/motion.md, docs/body-model.md)."""

from .. import _body, _geometry, _gl, _partflow, _pose, _proportions, _skeleton
from .._api import reexport

__all__ = reexport(globals(), _skeleton, _pose, _proportions, _geometry, _body, _partflow, _gl)
