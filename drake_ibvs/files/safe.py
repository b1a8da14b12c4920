"""One file, opened or written so that it is never a weapon: never through a symbolic link,
never blocking on a FIFO, never cut.

``open_regular`` opens a regular file without following a symbolic link (``O_NOFOLLOW``) and
without blocking on a FIFO (``O_NONBLOCK``), then checks it (``fstat``). ``write_atomically``
writes one file anywhere: a fresh temporary name (``mkstemp``: exclusive, never a planted link),
written, ``fsync``-ed, renamed; on failure the temporary is removed and the ``OSError`` names the
real file. It refuses to replace anything but a regular file. ``_remove_tree`` removes a folder
following no link.

Only the standard library is used.
"""

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

_SAFE = os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
_DIRECTORY = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC


def kind_of(mode: int) -> str:
    """``a file``, ``a folder``, ``a symbolic link``, ``a FIFO``, ... for an ``st_mode``."""
    for test, text in (
        (stat.S_ISREG, "a file"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISLNK, "a symbolic link"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a device"),
        (stat.S_ISBLK, "a device"),
    ):
        if test(mode):
            return text
    return "a special file"


def open_regular(path, flags: int, *, dir_fd=None, mode: int = 0o644) -> int:
    """A file descriptor of the regular file ``path``: opened without following a symbolic link
    (``O_NOFOLLOW``) and without blocking on a FIFO (``O_NONBLOCK``), then checked (``fstat``).

    Raises:
        OSError: ``ELOOP`` for a symbolic link, ``EINVAL`` for anything not a regular file (its
            message says what it is), or the ``open`` error; ``filename`` is ``path``.
    """
    try:
        fd = os.open(path, flags | _SAFE, mode, dir_fd=dir_fd)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise OSError(
                errno.ELOOP, "is a symbolic link (never followed)", os.fspath(path)
            ) from None
        if e.errno in (errno.ENXIO, errno.EISDIR, errno.EOPNOTSUPP):
            raise OSError(e.errno, "is not a regular file", os.fspath(path)) from None
        raise
    try:
        mode_ = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode_):
            raise OSError(errno.EINVAL, f"is {kind_of(mode_)}, not a regular file", os.fspath(path))
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _umask() -> int:
    """The process's umask (read without changing it where ``/proc`` tells it)."""
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def fsync_file(path, *, dir_fd=None) -> None:
    """Flushes the regular file ``path`` to disk (``fsync``); never follows a link."""
    fd = open_regular(path, os.O_RDONLY, dir_fd=dir_fd)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(path) -> None:
    """Flushes a folder's entries (renames) to disk; where the file system cannot, nothing."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _named(error: OSError, path) -> OSError:
    """``error`` as an OSError that names ``path`` (errno and message kept)."""
    code = error.errno if error.errno is not None else errno.EIO
    text = error.strerror or " ".join(str(error).split()) or os.strerror(code)
    return OSError(code, text, os.fspath(path))


def write_atomically(path, write) -> Path:
    """Writes ``path`` by calling ``write(temporary)`` on a fresh temporary file in its folder
    (its suffix kept, for writers that choose the format by it), ``fsync``-ing it and renaming it
    to ``path``: a reader (or a full disk) never sees a cut file under the real name.

    The temporary is made by ``mkstemp`` (exclusive: a planted link cannot stand in for it); an
    existing ``path`` that is not a regular file (a symbolic link, a FIFO, a folder) is refused,
    never replaced or followed. On failure the temporary is removed and an ``OSError`` names
    ``path``. Returns ``path``.
    """
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        mode = None
    except OSError as e:
        raise _named(e, path) from e
    if mode is not None and not stat.S_ISREG(mode):
        raise OSError(
            errno.EEXIST,
            f"exists and is {kind_of(mode)} (drake-ibvs replaces regular files only)",
            str(path),
        )
    try:
        fd, temporary = tempfile.mkstemp(
            prefix=f".{path.stem[:50]}.partial-", suffix=path.suffix[:16], dir=path.parent
        )
    except OSError as e:
        raise _named(e, path) from e
    try:
        try:
            os.fchmod(fd, 0o666 & ~_umask())
        finally:
            os.close(fd)
        write(Path(temporary))
        fsync_file(temporary)
        os.replace(temporary, path)
    except BaseException as error:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        if isinstance(error, OSError):
            raise _named(error, path) from error
        raise
    fsync_folder(path.parent)
    return path


def write_text_atomically(path, text: str) -> Path:
    """Writes a UTF-8 text file atomically (``write_atomically``)."""
    return write_atomically(path, lambda temporary: temporary.write_text(text, encoding="utf-8"))


def _unlink(name, dir_fd) -> None:
    """Removes the entry ``name`` of the folder ``dir_fd`` (a link itself, never its target); an
    absent one is fine."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(name, dir_fd=dir_fd)


def _remove_tree(dir_fd, name) -> None:
    """Removes the folder ``name`` (in ``dir_fd``) and everything in it, following no link (a
    link is removed, never what it points to)."""
    try:
        fd = os.open(name, _DIRECTORY, dir_fd=dir_fd)
    except FileNotFoundError:
        return
    except OSError as e:
        if e.errno in (errno.ENOTDIR, errno.ELOOP):
            _unlink(name, dir_fd)
            return
        raise
    try:
        for entry in os.listdir(fd):
            if stat.S_ISDIR(os.stat(entry, dir_fd=fd, follow_symlinks=False).st_mode):
                _remove_tree(fd, entry)
            else:
                _unlink(entry, fd)
    finally:
        os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.rmdir(name, dir_fd=dir_fd)


def _read_small(fd, limit) -> bytes:
    """At most ``limit`` + 1 bytes read from ``fd`` (enough to tell it is too long)."""
    chunks, size = [], 0
    while size <= limit:
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        chunks.append(chunk)
        size += len(chunk)
    return b"".join(chunks)
