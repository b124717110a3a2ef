"""pluggy hook specifications of recogpose (project name ``"recogpose"``).

A plugin is a module (or object) registered through the entry-point group
``recogpose.plugins``; it implements :func:`register_stage_classes`::

    from recogpose_core.hookspecs import hookimpl

    @hookimpl
    def register_stage_classes():
        return [MyFeature]

Hooks only register classes; they never run per frame.
"""

import pluggy

__all__ = ["PROJECT_NAME", "ENTRY_POINT_GROUP", "hookspec", "hookimpl", "RecogposeSpec"]

PROJECT_NAME = "recogpose"
ENTRY_POINT_GROUP = "recogpose.plugins"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)
hookimpl = pluggy.HookimplMarker(PROJECT_NAME)


class RecogposeSpec:
    """Namespace of the hook specifications (``pm.add_hookspecs(RecogposeSpec)``)."""

    @hookspec
    def register_stage_classes(self):
        """Return the stage classes this plugin offers.

        Returns
        -------
        list of type
            Subclasses of the stage bases in ``recogpose_core.STAGE_BASES``, each with a
            ``(kind, name)`` unique across all installed plugins.
        """
