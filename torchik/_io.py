"""Writing files: the checks on an output path and one atomic writer, used by every writer in torchik.

A file is written to a temporary file with a unique name beside its target, flushed and fsync'ed, then renamed over
the target in one step, so that a reader (or a crash, or Ctrl-C) sees the old file or the new one, never a part of
one; the temporary file is removed when anything fails.
"""

from __future__ import annotations

import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Callable

__all__ = ["atomic_write", "check_output_path", "write_bytes", "write_json", "write_text", "write_torch"]


def check_output_path(path: object, overwrite: bool, owner: str) -> Path:
    """Check before any work that ``path`` can be written: a file path in an existing, writable folder, and not an
    existing file unless ``overwrite``.

    Args:
        path: The file to write.
        overwrite: Whether an existing file may be replaced.
        owner: The caller, for the messages.

    Returns:
        ``Path(path)``.

    Raises:
        TypeError: If ``path`` is not a ``str`` or ``os.PathLike``.
        ValueError: If ``path`` is a folder, its folder does not exist or is not writable, or it exists and
            ``overwrite`` is False.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{owner}: path must be a str or os.PathLike, got {type(path).__name__}")
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{owner}: {str(target)!r} is a directory; expected a file path")
    if not target.parent.is_dir():
        raise ValueError(f"{owner}: the folder {str(target.parent)!r} does not exist")
    if target.exists() and not overwrite:
        raise ValueError(f"{owner}: {str(target)!r} exists; pass overwrite=True (--overwrite) to replace it")
    if not os.access(target.parent, os.W_OK):
        raise ValueError(f"{owner}: the folder {str(target.parent)!r} is not writable")
    return target


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], Any], *, owner: str | None = None) -> Path:
    """Call ``write(f)`` on a new temporary file beside ``path``, then replace ``path`` with it atomically.

    Args:
        path: The file to write (its folder must exist).
        write: Writes the content to the binary file object it is given.
        owner: The caller: with one, an ``OSError`` becomes a ``ValueError`` that names it and the file; without,
            the ``OSError`` is raised as it is.

    Returns:
        ``Path(path)``.
    """
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        if owner is None:
            raise
        raise ValueError(f"{owner}: cannot write {str(target)!r}: {err}") from err
    try:
        with os.fdopen(fd, "wb") as f:
            # mkstemp makes the file private (0600): give it the mode a plain open() would (the file it replaces
            # keeps its own mode), so that a result is readable where the user's files are.
            os.fchmod(f.fileno(), _mode_for(target))
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except OSError as err:
        Path(tmp).unlink(missing_ok=True)
        if owner is None:
            raise
        raise ValueError(f"{owner}: cannot write {str(target)!r}: {err}") from err
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _mode_for(target: Path) -> int:
    """The permission bits of a file written to ``target``: those of the file there, else ``0o666`` less the umask."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process's umask, read without changing it where the system says it (Linux), else by setting it back."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_bytes(path: str | os.PathLike, data: bytes, *, owner: str | None = None) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data), owner=owner)


def write_text(path: str | os.PathLike, text: str, *, owner: str | None = None) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write`)."""
    return write_bytes(path, text.encode("utf-8"), owner=owner)


def write_json(path: str | os.PathLike, obj: object, *, owner: str | None = None, **dumps: Any) -> Path:
    """Write ``obj`` as JSON (``indent=2`` unless ``dumps`` says otherwise) and a final newline, atomically."""
    dumps.setdefault("indent", 2)
    return write_text(path, json.dumps(obj, **dumps) + "\n", owner=owner)


def write_torch(path: str | os.PathLike, obj: object, *, owner: str | None = None) -> Path:
    """``torch.save(obj)`` to ``path`` atomically (see :func:`atomic_write`)."""
    import torch

    return atomic_write(path, lambda f: torch.save(obj, f), owner=owner)
