"""The built-in recogpose plugins (import package ``recogpose_plugins``).

Each subpackage is one entry point of the group ``recogpose.plugins`` (see pyproject.toml)
and implements the ``register_stage_classes`` hook, exactly as a third-party package does.
"""
