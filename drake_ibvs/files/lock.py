"""The locks of an output folder: its own lock file (``.drake-ibvs.lock``), opened without
following a symbolic link, without blocking on a FIFO, checked to be a regular file (``fstat``)
and ``flock``-ed exclusively, so that a second command into the folder fails at once; its
ancestors' lock files, held shared while the command writes inside them; a subfolder's, held while
the previous results in it are cleared. The lock file also records the command's temporary folder,
so that the next command recognises (and removes) the one a killed command left.

Only the standard library is used.
"""

import errno
import fcntl
import json
import os
import stat
from pathlib import Path

from drake_ibvs.files.names import _STAGING, LOCK_FILE, MARKER, FolderError
from drake_ibvs.files.safe import _DIRECTORY, _SAFE, open_regular


class FolderLock:
    """The lock half of ``OutputFolder`` (a base of it, not used alone).

    It reads the folder's ``path``, ``option``, ``_fd`` (the open folder) and ``_refuse``, and
    keeps ``_lock_fd``, ``lock_identity``, ``_created_lock``, ``_ancestor_fds`` and, for the
    subfolders being cleared, ``_open_fds``.
    """

    def _check_ancestors(self, held) -> None:
        """Refuses a folder inside one whose lock another command holds; holds each ancestor's
        lock shared while this command runs."""
        real = Path(os.path.realpath(self.path))
        for ancestor in real.parents:
            try:
                fd = os.open(ancestor / LOCK_FILE, os.O_RDONLY | _SAFE)
            except OSError:
                continue
            try:
                st = os.fstat(fd)
                if not stat.S_ISREG(st.st_mode) or (st.st_dev, st.st_ino) in held:
                    os.close(fd)
                    continue
                try:
                    fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except OSError:
                    os.close(fd)
                    raise self._refuse(
                        f"{self.path} is inside {ancestor}, which another drake-ibvs command is "
                        f"writing into (wait for it, or pick another {self.option})"
                    ) from None
            except FolderError:
                raise
            except BaseException:
                os.close(fd)
                raise
            self._ancestor_fds.append(fd)

    def _lock(self) -> None:
        """Opens (creating it if absent) and ``flock``-s the folder's lock file, a regular file
        never followed through a link. A command removes its lock file when it ends; one that
        opened the file just before may hold the lock of a removed file, so the lock counts only
        once the name still leads to the locked file (else the open and the lock are retried)."""
        for _ in range(100):
            self._open_lock()
            st = os.fstat(self._lock_fd)
            try:
                now = os.stat(LOCK_FILE, dir_fd=self._fd, follow_symlinks=False)
            except FileNotFoundError:
                now = None
            if now is not None and (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
                self.lock_identity = (st.st_dev, st.st_ino)
                return
            os.close(self._lock_fd)  # the lock of a file another command just removed
            self._lock_fd, self._created_lock = None, False
        raise self._refuse(f"{self.path}: its lock file keeps changing (another command?)")

    def _open_lock(self) -> None:
        where = self.path / LOCK_FILE
        try:
            try:
                self._lock_fd = open_regular(
                    LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_EXCL, dir_fd=self._fd, mode=0o644
                )
                self._created_lock = True
            except FileExistsError:
                self._lock_fd = open_regular(LOCK_FILE, os.O_RDWR, dir_fd=self._fd)
        except OSError as e:
            if e.errno in (errno.ELOOP, errno.EINVAL, errno.ENXIO, errno.EISDIR, errno.EOPNOTSUPP):
                raise self._refuse(
                    f"{where} {e.strerror}, not drake-ibvs's lock file: remove it, or pick "
                    f"another {self.option}"
                ) from None
            raise self._refuse(f"cannot write to {self.path}: {e.strerror or e}") from None
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise self._refuse(
                f"{self.path} is in use by another drake-ibvs command (wait for it, or pick "
                f"another {self.option})"
            ) from None

    @staticmethod
    def _record(lock_fd) -> str | None:
        """The temporary folder a lock file records (its command's, if it was killed)."""
        try:
            data = json.loads(os.pread(lock_fd, 4096, 0) or b"{}")
        except (OSError, ValueError):
            return None
        name = data.get("staging") if isinstance(data, dict) else None
        return name if isinstance(name, str) and _STAGING.fullmatch(name) else None

    def _write_record(self, staging: str | None) -> None:
        """Records the command's staging folder in its lock file (None: nothing to clean)."""
        data = json.dumps({"written_by": MARKER, "pid": os.getpid(), "staging": staging})
        os.ftruncate(self._lock_fd, 0)
        os.pwrite(self._lock_fd, (data + "\n").encode(), 0)
        os.fsync(self._lock_fd)

    def _hold(self, dir_fd, where: Path):
        """(fd, recorded staging) of the lock file in a subfolder, held exclusively (a command
        writing there refuses the clean-up); (None, None) without one."""
        try:
            fd = open_regular(LOCK_FILE, os.O_RDONLY, dir_fd=dir_fd)
        except FileNotFoundError:
            return None, None
        except OSError as e:
            raise self._refuse(
                f"{where / LOCK_FILE} {e.strerror}, not drake-ibvs's lock file: remove it, or "
                f"pick another {self.option}"
            ) from None
        self._open_fds.append(fd)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise self._refuse(
                f"{where} is in use by another drake-ibvs command (wait for it, or pick another "
                f"{self.option})"
            ) from None
        return fd, self._record(fd)

    def _in_use(self, dir_fd, name) -> bool:
        """Whether the folder ``name`` holds a lock another command holds."""
        try:
            sub = os.open(name, _DIRECTORY, dir_fd=dir_fd)
        except OSError:
            return False
        try:
            fd = open_regular(LOCK_FILE, os.O_RDONLY, dir_fd=sub)
        except OSError:
            return False
        finally:
            os.close(sub)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            return True
        finally:
            os.close(fd)
        return False

    def _holds_lock_file(self) -> bool:
        """Whether the folder's lock file is still the file this command locked."""
        now = os.stat(LOCK_FILE, dir_fd=self._fd, follow_symlinks=False)
        return (now.st_dev, now.st_ino) == self.lock_identity
