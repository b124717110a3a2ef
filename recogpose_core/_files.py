"""Checks on input paths shared by the config and video readers.

A named pipe blocks the reader until a writer comes; ``/dev/zero`` never ends; a directory
or a socket cannot be read at all. :func:`not_regular_reason` names what a path is when it
is not a regular file, so the callers can refuse it in one line before opening it.
"""

from __future__ import annotations

import os
import stat

__all__ = ["NotRegularFile", "FileTooLarge", "not_regular_reason", "read_regular_file"]


class NotRegularFile(ValueError):
    """The path is not a regular file; ``args[0]`` says what it is (``"a named pipe (FIFO)"``)."""


class FileTooLarge(ValueError):
    """The file is larger than allowed; ``args[0]`` gives its size and the limit."""

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a named pipe (FIFO)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def not_regular_reason(mode: int) -> str | None:
    """What a file of ``st_mode`` is when it is not a regular file; None for a regular file.

    Parameters
    ----------
    mode : int
        ``os.stat(path).st_mode`` (symlinks followed).

    Returns
    -------
    str or None
        E.g. ``"a named pipe (FIFO)"``, ``"a character device"``.
    """
    if stat.S_ISREG(mode):
        return None
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def read_regular_file(path, *, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``, without ever blocking.

    The file is opened non-blocking and checked on the open descriptor, so a named pipe or a
    device put in place of the file is refused instead of read.

    Parameters
    ----------
    path : str or os.PathLike
    max_bytes : int
        Larger files are refused.

    Returns
    -------
    bytes

    Raises
    ------
    OSError
        The file cannot be opened (missing, permission denied, a symlink loop, ...).
    NotRegularFile
        Not a regular file (``args[0]``: ``"a named pipe (FIFO)"``, ...).
    FileTooLarge
        More than ``max_bytes`` (``args[0]``: ``"N bytes, more than M"``).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        reason = not_regular_reason(st.st_mode)
        if reason is not None:
            raise NotRegularFile(reason)
        if st.st_size > max_bytes:
            raise FileTooLarge(f"{st.st_size} bytes, more than {max_bytes}")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:  # grew while being read
        raise FileTooLarge(f"more than {max_bytes} bytes")
    return data
