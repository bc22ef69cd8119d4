"""Files and folders the user names as outputs: checked before any work starts, replaced only once
they are complete, and every OS error turned into one ``OutputError`` naming the path and saying
what is wrong (a file in the way, a read-only file system, a full disk ...)."""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pagstream.errors import OutputError

__all__ = ["why", "output_error", "check_file", "check_folder", "check_not_special", "partial_name", "replacing"]

_WHY = {
    errno.ENOSPC: "no space left on the device (disk full)",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (file system or process file-size limit reached)",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EISDIR: "it is a folder",
    errno.ENAMETOOLONG: "name too long",
}


def _file_in_the_way(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` (or ``path`` itself) when it is not a folder."""
    for p in (path, *path.parents):
        if os.path.lexists(p):
            return None if p.is_dir() else p
    return None


def why(err: OSError, path: str | os.PathLike | None = None) -> str:
    """What went wrong, in words (``path``: the folder or file being created, to find a file in the way)."""
    if err.errno in (errno.ENOTDIR, errno.EEXIST, errno.ENOENT) and path is not None:
        blocker = _file_in_the_way(Path(path))
        if blocker is not None:
            return f"{blocker} is a file, not a folder"
    if err.errno in _WHY:
        return _WHY[err.errno]
    return (err.strerror or str(err)).lower()


def output_error(path: str | os.PathLike, err: OSError, doing: str = "cannot write") -> OutputError:
    """``OutputError("PATH: DOING: WHY")`` for an OS error met while writing ``path``."""
    return OutputError(f"{os.fspath(path)}: {doing}: {why(err, Path(path).parent)}")


def _folder_problem(folder: Path) -> str | None:
    """Why new files cannot be made in ``folder`` (created if needed), or None when they can."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        blocker = _file_in_the_way(folder)
        return f"{blocker} is a file, not a folder" if blocker is not None else f"cannot create the folder: {why(err)}"
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".pagstream-", suffix=".check")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        return f"cannot create files in {folder}: {why(err)}"
    with contextlib.suppress(OSError, AttributeError):  # a disk already full: say so now, not halfway
        st = os.statvfs(folder)
        if (st.f_bfree if os.geteuid() == 0 else st.f_bavail) == 0:
            return f"{folder} is on a full disk: {_WHY[errno.ENOSPC]}"
    return None


def check_folder(path: str | os.PathLike) -> Path:
    """``path`` as a folder that exists and takes new files (created if needed); OutputError naming it if not."""
    out = Path(path)
    problem = _folder_problem(out)
    if problem:
        raise OutputError(f"{out}: unusable output folder: {problem}")
    return out


def check_not_special(path: str | os.PathLike) -> None:
    """OutputError naming ``path`` when it exists and is not a regular file (a device such as
    /dev/null or /dev/full, a FIFO, a socket): written in place it blocks or fails, replaced or
    removed on a failure it is gone (as root, the system's own /dev entries). A symbolic link is
    judged by what it points to."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise OutputError(f"{os.fspath(path)}: cannot write: not a regular file (a device, FIFO or socket)")


def check_file(path: str | os.PathLike) -> Path:
    """Fail now, before any work, when the file ``path`` could not be written: its folder is created
    and must take new files; ``path`` must not be a folder. Nothing is left behind."""
    p = Path(path)
    if p.is_dir() or os.fspath(path).endswith(("/", os.sep)):
        raise OutputError(f"{os.fspath(path)}: cannot write: it is a folder (give a file name)")
    check_not_special(p)
    problem = _folder_problem(p.parent)
    if problem:
        raise OutputError(f"{p}: cannot write: {problem}")
    if os.path.lexists(p) and not os.access(p, os.W_OK):
        raise OutputError(f"{p}: cannot write: permission denied")
    return p


def partial_name(path: str | os.PathLike) -> Path:
    """A fresh hidden name beside ``path`` for writing it before it replaces ``path`` (same suffix)."""
    p = Path(path)
    return p.with_name(f".{p.name}.{os.getpid()}-{os.urandom(3).hex()}.partial{p.suffix}")


@contextlib.contextmanager
def replacing(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without an error the temporary file
    replaces ``path`` at once (a reader never sees half a file, an old file is kept until then).
    On any error the temporary file is removed; an OSError becomes an OutputError naming ``path``."""
    final = Path(path)
    check_not_special(final)
    tmp = partial_name(final)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, final)
    except OSError as err:
        raise output_error(final, err) from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
