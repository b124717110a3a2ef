"""Exception types. Every error a user can cause derives from :class:`RecogposeError`.

The CLI prints ``str(exc)`` of a RecogposeError as one line and exits non-zero; it never
shows a traceback for these. Messages name the problem *and* the fix.
"""

__all__ = [
    "RecogposeError",
    "ConfigError",
    "PluginError",
    "InputError",
    "LibraryError",
    "NotBuiltError",
    "RecogposeWarning",
]


class RecogposeError(Exception):
    """Base class of all user-facing errors."""

    exit_code = 1


class ConfigError(RecogposeError, ValueError):
    """A pipeline config (or a stage's params) is invalid."""

    exit_code = 2


class PluginError(RecogposeError, LookupError):
    """A plugin is unknown, duplicated, or failed to load."""

    exit_code = 2


class InputError(RecogposeError, ValueError):
    """An input file (video, mocap, ground truth, track) is missing, empty or malformed."""

    exit_code = 3


class LibraryError(RecogposeError):
    """A pose library is missing, corrupt, or of an unsupported format version."""

    exit_code = 4


class NotBuiltError(RecogposeError):
    """A command whose stage is not available in this build."""

    exit_code = 5


class RecogposeWarning(UserWarning):
    """Something the user should know that does not stop the job (e.g. undecodable frames at
    the end of a video). The CLI prints it as one line ``recogpose: warning: ...``."""
