"""Atomic file writes: a reader sees the old file or the new one, never
half of one. Internal API of :mod:`imuarray.calibration` (result files, the
fleet summary) and :mod:`imuarray.cli`; the dataset writers may use it too.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write"]


def _exists_error(path):
    return FileExistsError(errno.EEXIST, f"{str(path)!r} exists; pass overwrite=True "
                           f"(CLI: --force) to replace it", str(path))


def atomic_write(path, text, *, overwrite):
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically.

    The text goes to a temporary file in the target directory, is flushed to
    disk (``fsync``) and then renamed onto ``path``: a reader sees the old
    file or the new one, never half of one, and an interrupted write leaves
    whatever was there before (and no temporary file). A replaced file keeps
    its permissions; a new one gets those the umask allows.

    Parameters
    ----------
    path : pathlib.Path
    text : str
    overwrite : bool, keyword-only
        Replace an existing file. Without it an existing ``path`` (also one
        that appears while writing) is refused.

    Raises
    ------
    FileExistsError
        ``path`` exists and ``overwrite`` is False.
    FileNotFoundError
        The directory of ``path`` does not exist.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> with tempfile.TemporaryDirectory() as d:
    ...     atomic_write(Path(d) / "a.txt", "one\\n", overwrite=False)
    ...     atomic_write(Path(d) / "a.txt", "two\\n", overwrite=True)
    ...     (Path(d) / "a.txt").read_text()
    'two\\n'
    """
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise FileNotFoundError(errno.ENOENT, f"directory {str(directory)!r} does not exist; "
                                f"create it first", str(directory))
    if not overwrite and os.path.lexists(path):
        raise _exists_error(path)
    try:
        mode = os.stat(path).st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        if overwrite:
            os.replace(tmp, path)
        else:
            _rename_no_clobber(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(directory)


def _rename_no_clobber(tmp, path):
    """Move ``tmp`` onto ``path`` unless ``path`` appeared meanwhile."""
    try:
        os.link(tmp, path)  # atomic, fails if path exists
    except FileExistsError:
        raise _exists_error(path) from None
    except OSError:  # no hard links on this file system: check, then rename
        if os.path.lexists(path):
            raise _exists_error(path) from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)


def _fsync_dir(directory):
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # not possible everywhere (Windows); the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
