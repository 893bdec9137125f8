"""Atomic outputs: a file or folder appears complete at its final path, or not at all."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from mvrope.errors import InputFileError


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()
FILE_MODE = 0o666 & ~_UMASK
DIR_MODE = 0o777 & ~_UMASK
"""Modes of what is written: those of a plain open() / mkdir() under the process's umask (read at
import), not the 0600 / 0700 that tempfile gives its temporary names: outputs are shared (a data set
on a cluster's storage, a suite read by CI as another user)."""


def write_failure(folder: str | Path, exc: OSError, name: str | None = None) -> InputFileError:
    """The one-line error for an OSError (ENOSPC, EACCES, EROFS ...) while writing ``folder``
    (``name``: the file inside it, when known); the caller removes what was written."""
    what = name or (Path(exc.filename).name if getattr(exc, "filename", None) else None)
    reason = exc.strerror or str(exc) or type(exc).__name__
    return InputFileError(folder, f"cannot write{f' {what}' if what else ''}: {reason}; nothing was written")


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_output_file(path: str | Path, data: bytes | str) -> None:
    """An output the user asked for (a report, a checkpoint), written atomically: an OSError (a full
    disk, no permission) is the one-line InputFileError naming ``path``, and nothing is left there
    (unlike :func:`write_bytes_atomic`, whose callers may treat a failed write as harmless)."""
    data = data.encode("utf-8") if isinstance(data, str) else data
    try:
        write_bytes_atomic(path, data)
    except OSError as exc:
        raise write_failure(path, exc, Path(path).name) from None


class AtomicDirectory:
    """Build a folder under a hidden temporary name beside ``final``; :meth:`commit` renames it.

    If ``final`` exists and is not empty, it is an error unless ``overwrite``; then the old folder
    is replaced in one rename and removed afterwards. Leaving the ``with`` block by an exception
    removes the temporary folder, so no partial output is ever left at ``final``; an OSError
    there (ENOSPC, EACCES ...) becomes the one-line InputFileError naming ``final``.
    """

    def __init__(self, final: str | Path, overwrite: bool = False):
        self.final = Path(final)
        if self.final.exists() and not self.final.is_dir():
            raise InputFileError(self.final, "exists and is not a folder")
        if self.final.is_dir() and any(self.final.iterdir()) and not overwrite:
            raise InputFileError(self.final, "folder exists and is not empty (pass --overwrite to replace it)")
        try:
            self.final.parent.mkdir(parents=True, exist_ok=True)
            self.path = Path(tempfile.mkdtemp(dir=self.final.parent, prefix=f".{self.final.name}.", suffix=".partial"))
            os.chmod(self.path, DIR_MODE)
        except OSError as exc:
            raise write_failure(self.final, exc) from None
        self._committed = False

    def commit(self) -> Path:
        """Rename the finished folder into place; an OSError removes it and is the one-line error."""
        trash = None
        try:
            if self.final.exists():
                trash = Path(tempfile.mkdtemp(dir=self.final.parent, prefix=f".{self.final.name}.", suffix=".old"))
                os.replace(self.final, trash / "old")
                try:
                    os.replace(self.path, self.final)
                except OSError:
                    os.replace(trash / "old", self.final)  # put the old folder back
                    raise
                shutil.rmtree(trash, ignore_errors=True)
            else:
                os.replace(self.path, self.final)
        except OSError as exc:
            if trash is not None and not (trash / "old").exists():  # else the old folder is still in it
                shutil.rmtree(trash, ignore_errors=True)
            self.abort()
            raise write_failure(self.final, exc) from None
        self._committed = True
        return self.final

    def abort(self) -> None:
        if not self._committed:
            shutil.rmtree(self.path, ignore_errors=True)

    def __enter__(self) -> "AtomicDirectory":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
            if isinstance(exc, OSError):  # a write inside the block failed (disk full, permissions)
                raise write_failure(self.final, exc) from None
