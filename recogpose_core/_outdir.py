"""Output folders that are published whole: one policy for every command that writes a folder.

A command's outputs are written into a hidden staging folder beside ``--out``
(``.<name>.staging-<host>-<pid>-<random>``) and moved into place, together, when the command has
finished; a reader sees the earlier folder or the new one, never a mix, and a command that
fails or is killed leaves the earlier folder as it was. The last file written into the
staging folder is the completion marker :data:`OUTPUT_MARKER` (JSON: the command, the
recogpose version, the time and the list of files), which is also how a later run recognises
a folder that recogpose wrote.

The checks (:func:`check_output_dir`) run before any work:

- ``--out`` is not empty-named, not a file, not the current directory or one of its parents;
- no input (video, config, background, library, ...) lies inside it, and it is not the pose
  library or inside it;
- an existing folder is replaced only with ``overwrite=True`` and only if recogpose wrote
  everything in it (its marker lists every file; subfolders with a marker of their own count
  as recogpose's); any other non-empty folder is refused;
- the parent folder is writable (the staging folder is created there at once).

Files are created with the permissions the umask allows (``0666 & ~umask``), folders with
``0777 & ~umask``.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Iterable

from ._errors import ConfigError, InputError

__all__ = [
    "OUTPUT_MARKER",
    "OutputDir",
    "add_to_output",
    "check_output_dir",
    "file_mode",
    "package_version",
    "read_output_marker",
    "replace_folder",
    "write_bytes_atomic",
    "write_figure_atomic",
]

OUTPUT_MARKER = ".recogpose-output.json"
"""Completion marker of a published output folder (docs/formats.md, "Output folders")."""

_UMASK_LOCK = threading.Lock()


def package_version() -> str:
    """The installed recogpose version (``"unknown"`` in a source checkout that is not installed)."""
    try:
        from importlib.metadata import version

        return version("recogpose")
    except Exception:
        return "unknown"


def _umask() -> int:
    with _UMASK_LOCK:  # os.umask can only be read by setting it
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """Permission bits of a new file under the current umask (``0o666 & ~umask``)."""
    return 0o666 & ~_umask()


def write_bytes_atomic(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same directory, rename).

    The file gets the permissions the umask allows (``0o666 & ~umask``), as ``open`` would
    give it; a failed write (full disk, ...) leaves any earlier ``path`` untouched.

    Raises
    ------
    InputError
        The target directory does not exist.
    OSError
        The write failed (the temporary file is removed).
    """
    path = Path(path)
    if not path.parent.exists():
        raise InputError(f"cannot write {str(path)!r}: directory {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_figure_atomic(fig, path, *, dpi: float) -> Path:
    """Save a matplotlib figure as PNG to ``path`` atomically (:func:`write_bytes_atomic`) and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def replace_folder(staged, out) -> None:
    """Move the complete folder ``staged`` to ``out`` (same file system), replacing ``out``.

    A non-empty ``out`` is first renamed aside and removed once ``staged`` is in place (put
    back if that move fails); an empty or missing ``out`` is replaced by one rename. A reader
    sees the old folder or the new one, never a mix.
    """
    staged, out = Path(staged), Path(out)
    if out.is_dir() and any(out.iterdir()):
        trash = out.with_name(f".{out.name}.old-{uuid.uuid4().hex[:8]}")
        os.replace(out, trash)
        try:
            os.replace(staged, out)
        except BaseException:
            os.replace(trash, out)
            raise
        shutil.rmtree(trash, ignore_errors=True)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staged, out)  # over an empty folder, or none


def read_output_marker(folder) -> dict | None:
    """The completion marker of an output folder as a dict, or None if it has none (or a bad one)."""
    try:
        doc = json.loads((Path(folder) / OUTPUT_MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("files"), list):
        return None
    return doc


def _write_marker(folder: Path, marker: dict) -> None:
    write_bytes_atomic(folder / OUTPUT_MARKER, (json.dumps(marker, indent=1) + "\n").encode("utf-8"))


def add_to_output(folder, name: str, data: bytes) -> Path:
    """Write one more file into a published output folder, listed in its marker.

    The marker is updated first (atomically), then the file is written atomically: a run
    killed in between leaves a marker that lists a missing file, never an unlisted file, so
    the folder stays recogpose's.

    Parameters
    ----------
    folder : path
        A folder with a completion marker.
    name : str
        The file's name in ``folder`` (no subfolder).
    data : bytes

    Returns
    -------
    Path

    Raises
    ------
    InputError
        ``folder`` has no marker, or ``name`` is not a plain file name.
    """
    folder = Path(folder)
    if not name or Path(name).name != name or name in (".", "..", OUTPUT_MARKER):
        raise InputError(f"cannot add {name!r} to {str(folder)!r}: give a plain file name")
    marker = read_output_marker(folder)
    if marker is None:
        raise InputError(f"{str(folder)!r} is not a published recogpose output (no {OUTPUT_MARKER})")
    if name not in marker["files"]:
        _write_marker(folder, {**marker, "files": sorted([*map(str, marker["files"]), name])})
    write_bytes_atomic(folder / name, data)
    return folder / name


def _foreign_entries(folder: Path, marker: dict) -> list[str]:
    """Entries of a marked folder that recogpose did not write (relative paths)."""
    listed = {str(f) for f in marker["files"]}
    foreign = []
    for dirpath, dirs, files in os.walk(folder):
        rel = Path(dirpath).relative_to(folder)
        for d in list(dirs):
            sub = Path(dirpath) / d
            if read_output_marker(sub) is not None:  # a nested recogpose output (e.g. eval/)
                dirs.remove(d)
        for f in files:
            r = str(rel / f) if str(rel) != "." else f
            if r != OUTPUT_MARKER and r not in listed:
                foreign.append(r)
    return sorted(foreign)


def _resolve(path) -> Path:
    return Path(os.path.realpath(os.fspath(path)))  # absolute, symlinks followed


def check_output_dir(
    out,
    *,
    command: str,
    inputs: Iterable = (),
    library=None,
    overwrite: bool = False,
    replace_own: bool = False,
    collection: bool = False,
    recognise=None,
    option: str = "--out",
) -> Path:
    """Check that ``out`` may receive a command's outputs; return it resolved.

    Parameters
    ----------
    out : path
        The output folder (``--out``).
    command : str, keyword-only
        The command writing it (``"track"``, ``"segment"``, ...), for messages and the marker.
    inputs : iterable of path or None, keyword-only
        Files and folders the command reads (None entries are ignored): none may lie inside
        ``out``, which the command replaces.
    library : path, optional, keyword-only
        The pose library the command reads: ``out`` may be neither the library nor inside it.
    overwrite : bool, keyword-only
        Replace an earlier recogpose output in ``out`` (``--overwrite``).
    replace_own : bool, keyword-only
        Replace an earlier output of the same ``command`` without ``overwrite`` (the demo).
    collection : bool, keyword-only
        ``out`` is a root that holds one output folder per item (batch tracking), each
        published on its own: only the name, the current folder, the library and the inputs
        are checked, not what the root already holds.
    recognise : callable, optional, keyword-only
        ``recognise(folder) -> bool``: the folder is a recogpose output of a format that keeps
        its own manifest instead of the marker (a pose library); it is then replaced whole
        with ``overwrite``.
    option : str, keyword-only
        The option's name in messages.

    Raises
    ------
    ConfigError
        ``out`` is empty-named, a file, the current directory, holds an input, is the library,
        or holds something recogpose did not write (exit 2).
    """
    text = os.fspath(out) if out is not None else ""
    if not str(text).strip():
        raise ConfigError(f"{option} is empty (an unset shell variable?); name the folder to write into")
    resolved = _resolve(text)
    if resolved.exists() and not resolved.is_dir():
        what = "a file, not a folder" if resolved.is_file() else "not a folder"
        raise ConfigError(f"{option} {text} is {what}; choose another {option}")
    cwd = _resolve(os.getcwd())
    if cwd.is_relative_to(resolved):
        raise ConfigError(f"{option} {text} is the current folder or one of its parents, which this command would "
                          f"replace; name a new folder, e.g. {option} {command}-out")
    if library is not None:
        lib = _resolve(library)
        if resolved.is_relative_to(lib):
            raise ConfigError(f"{option} {text} is the pose library {library} or inside it; write outputs elsewhere")
    for item in inputs:
        if item is None or not str(os.fspath(item)).strip():
            continue
        p = _resolve(item)
        if p.is_relative_to(resolved):
            raise ConfigError(f"input {os.fspath(item)} is inside {option} {text}, which this command replaces; "
                              f"move it or choose another {option}")
    if resolved.is_dir() and not collection:
        try:
            entries = os.listdir(resolved)
        except OSError as exc:
            raise ConfigError(f"{option} {text} cannot be read ({exc.strerror}); choose another {option}") from None
        if entries:
            marker = read_output_marker(resolved)
            if marker is None and recognise is not None and recognise(resolved):
                marker = {"command": command, "files": None}
            if marker is None:
                raise ConfigError(f"{option} {text} already exists and was not written by recogpose (it holds "
                                  f"{sorted(entries)[0]!r}); choose a new or empty folder")
            own = replace_own and marker.get("command") == command
            if not (overwrite or own):
                raise ConfigError(f"{option} {text} holds an earlier recogpose {marker.get('command', '')} output; "
                                  f"pass --overwrite to replace it, or choose another {option}")
            foreign = [] if marker["files"] is None else _foreign_entries(resolved, marker)
            if foreign:
                raise ConfigError(f"{option} {text} holds files recogpose did not write ({foreign[0]!r}"
                                  f"{f' and {len(foreign) - 1} more' if len(foreign) > 1 else ''}); move them "
                                  f"or choose another {option}")
    return resolved


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _staging_prefix(out: Path) -> str:
    return f".{out.name}.staging-{socket.gethostname()}-"


def _remove_stale_staging(out: Path) -> None:
    """Staging folders of ``out`` left by killed runs on this host (their process is gone)."""
    prefix = _staging_prefix(out)
    try:
        names = os.listdir(out.parent)
    except OSError:
        return
    for name in names:
        if not name.startswith(prefix):
            continue
        pid = name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(out.parent / name, ignore_errors=True)


class OutputDir:
    """Stage a command's outputs and publish them whole (the policy of this module).

    The checks run in the constructor, before any work; ``with`` creates the staging folder
    (so an unwritable parent is found at once) and yields its path; leaving the block without
    an exception writes the marker and moves the folder into place, with an exception it
    removes the staging folder and leaves ``out`` untouched.

    Parameters
    ----------
    out : path
    command : str, keyword-only
    inputs, library, overwrite, replace_own, option
        As in :func:`check_output_dir`.

    Examples
    --------
    >>> with OutputDir(args.out, command="segment", inputs=[args.video]) as stage:  # doctest: +SKIP
    ...     write_bytes_atomic(stage / "foreground.csv", data)
    """

    def __init__(self, out, *, command: str, inputs: Iterable = (), library=None, overwrite: bool = False,
                 replace_own: bool = False, option: str = "--out"):
        self.command = command
        self.out = check_output_dir(out, command=command, inputs=list(inputs), library=library, overwrite=overwrite,
                                    replace_own=replace_own, option=option)
        self._check = dict(command=command, library=library, overwrite=overwrite, replace_own=replace_own,
                           option=option)
        self.stage: Path | None = None

    def __enter__(self) -> Path:
        parent = self.out.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            _remove_stale_staging(self.out)
            stage = Path(tempfile.mkdtemp(prefix=f"{_staging_prefix(self.out)}{os.getpid()}-", dir=parent))
        except OSError as exc:
            raise InputError(f"cannot write into {str(parent)!r} ({exc.strerror}); choose a writable "
                             f"{self._check['option']}") from None
        self.stage = stage
        return stage

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            shutil.rmtree(self.stage, ignore_errors=True)
            return False
        try:
            self._publish()
        except BaseException:
            shutil.rmtree(self.stage, ignore_errors=True)
            raise
        return False

    def path(self, staged) -> Path:
        """Where ``staged`` is once published: a path inside the staging folder moves with it,
        any other path stays as it is."""
        staged = Path(staged)
        if self.stage is None or not staged.is_relative_to(self.stage):
            return staged
        return self.out / staged.relative_to(self.stage)

    def _publish(self) -> None:
        stage = self.stage
        files = sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file())
        dir_mode = 0o777 & ~_umask()
        for p in [stage, *(q for q in stage.rglob("*") if q.is_dir())]:
            os.chmod(p, dir_mode)
        marker = {"format": "recogpose-output", "command": self.command, "recogpose_version": package_version(),
                  "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "files": files}
        _write_marker(stage, marker)
        # the folder may have changed while the command ran: check it again, then swap
        check_output_dir(self.out, inputs=(), **self._check)
        replace_folder(stage, self.out)
