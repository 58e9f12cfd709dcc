"""Writes that survive a kill or a power loss: a temporary file, fsynced, renamed over the old one."""

from __future__ import annotations

import errno
import os
import stat
from contextlib import contextmanager
from pathlib import Path


def require_space(directory: Path, nbytes: int) -> None:
    """Raise ENOSPC (an OSError naming ``directory``) unless ``nbytes`` more fit there: HDF5 can
    crash the process when a disk fills up in the middle of a file, so the room is checked first."""
    try:
        stat = os.statvfs(directory)
    except OSError:
        return  # no figure to go by: let the write say
    if stat.f_flag & os.ST_RDONLY:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(directory))
    free = stat.f_bavail * stat.f_frsize
    if nbytes > free:
        raise OSError(errno.ENOSPC, f"no space left on the device ({nbytes / 2**20:.3g} MiB needed, "
                                    f"{free / 2**20:.3g} MiB free)", str(directory))


def fsync_directory(directory: Path) -> None:
    """Make a rename or unlink in ``directory`` durable (a no-op where directories cannot be opened)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def replace_durably(tmp: Path, path: Path) -> None:
    """fsync the finished temporary file ``tmp``, rename it to ``path`` and make the rename durable;
    on any failure ``tmp`` is removed and ``path`` is as it was."""
    try:
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def refuse_unless_regular(path: Path) -> None:
    """Raise ValueError unless ``path`` is absent or a regular file: a write renames a new file over
    ``path``, which would replace a device, a link, a directory or a pipe with a plain file."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if not stat.S_ISREG(mode):
        kind = ("a symbolic link" if stat.S_ISLNK(mode) else "a directory" if stat.S_ISDIR(mode)
                else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
        raise ValueError(f"{path} is {kind}: an output replaces only a regular file")


@contextmanager
def durable_file(path: Path, unique: bool = False):
    """A temporary path beside ``path`` for the block to write; when the block ends it is fsynced
    and renamed to ``path`` (durably), when the block fails it is removed and ``path`` is as it was.
    ``path`` must be absent or a regular file. The temporary name is fixed (a run directory has one
    writer, and its repair knows the name), or ``unique`` to this process, for outputs that two
    processes may write at once."""
    path = Path(path)
    refuse_unless_regular(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp" if unique else f".{path.name}.tmp")
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    replace_durably(tmp, path)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path``: a kill at any instant leaves the old file or the new one."""
    with durable_file(path) as tmp:
        tmp.write_bytes(data)
