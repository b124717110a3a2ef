"""Built-in retrieval plugins."""

from recogpose_core.hookspecs import hookimpl


@hookimpl
def register_stage_classes():
    return []
