"""An output folder claimed by one command (``OutputFolder``): the tool deletes or replaces only
what it can prove it wrote, never follows a symbolic link, never blocks on a FIFO, never leaves a
cut file.

An output folder (``OutputFolder.claim``) is, before any work:

1. created, opened, and checked against its ancestors: a folder inside one that another command
   is writing into (its lock held) is refused, and each ancestor's lock is then held shared, so
   that no command can claim it while this one writes inside it (``compare`` and a ``simulate``
   into one of its per-Jacobian subfolders never write into one folder);
2. locked: ``.drake-ibvs.lock``, opened without following a symbolic link, without blocking on a
   FIFO, and checked to be a regular file (``fstat``), then ``flock``-ed: a second command into the
   folder fails at once;
3. inspected: every entry must be the lock, the folder's manifest (``.drake-ibvs.json``, with the
   tool's marker, written by a previous command), a regular file or a folder that the manifest
   lists under a name drake-ibvs writes (``is_known_file_name``; a subfolder needs its own
   manifest, recursively), or the temporary folder of a command that was killed (the one its lock
   file records). Anything else (a file of yours, a symbolic link, a FIFO, a stray
   ``summary.json``) refuses the folder with one line naming it, before anything is deleted;
4. emptied of the previous command's files (completion markers first, the manifest last), and
   given a private temporary folder (``staging``, ``.drake-ibvs.staging-XXXX``, mode 0700).

The command writes everything into ``staging``; ``commit`` then syncs every file to disk, writes
the manifest (and one in each subfolder), and renames each entry to its real name (completion
markers such as ``summary.json`` last). On failure or interruption ``close`` removes the
temporary folder: a real name is never cut, and nothing is left behind.

The lock is ``files.lock``'s, the manifest and the clearing ``files.contents``'s; this module
holds the claim's and the commit's order.

Only the standard library is used (and ``interrupts``).
"""

import contextlib
import os
import secrets
import stat
from pathlib import Path

from drake_ibvs import interrupts
from drake_ibvs.files.contents import FolderContents
from drake_ibvs.files.lock import FolderLock
from drake_ibvs.files.names import LOCK_FILE, STAGING_PREFIX, FolderError, _commit_order
from drake_ibvs.files.safe import _DIRECTORY, _named, _remove_tree, _unlink, fsync_file


class OutputFolder(FolderLock, FolderContents):
    """An output folder claimed by one command (see the module's description).

    Attributes:
        path: the folder, as given.
        option: the command-line option that named it (``--out``), for messages.
        staging: the private temporary folder the command writes into (None once committed or
            closed).
        committed: whether ``commit`` moved the files into place.
    """

    def __init__(self, path, option: str = "--out", command: str = ""):
        self.path = Path(path)
        self.option = option
        self.command = command
        self.staging: Path | None = None
        self.committed = False
        self.lock_identity = None
        self._fd = None
        self._lock_fd = None
        self._ancestor_fds = []
        self._staging_name = None
        self._open_fds = []
        self._created_lock = False
        self._created_folders = []

    # ---- claiming -------------------------------------------------------------------------

    @classmethod
    def claim(cls, path, option: str = "--out", *, command: str = "", held=()) -> "OutputFolder":
        """Creates, locks, checks and empties the folder ``path``; returns it with its
        ``staging`` folder ready.

        Args:
            option: the option that named it, for messages (``--out``).
            command: the command, recorded in the manifest.
            held: ``(st_dev, st_ino)`` of lock files this process already holds (not an
                ancestor in use by another command).

        Raises:
            FolderError: one line naming the option and the offending path: a folder in use, a
                name the file system refuses, or an entry drake-ibvs did not write.
        """
        folder = cls(path, option, command)
        try:
            folder._claim(set(held))
        except BaseException:
            folder.close()
            raise
        return folder

    def _refuse(self, message) -> FolderError:
        """A refusal naming the folder's option."""
        return FolderError(self.option, message)

    def _claim(self, held) -> None:
        """Creates, opens, checks the ancestors of, locks, inspects and empties the folder, then
        makes its staging folder (see the module's description)."""
        text = os.fspath(self.path)
        if not text:
            raise self._refuse("must not be empty")
        if "\x00" in text:
            raise self._refuse("must not contain a NUL character")
        missing = [p for p in [self.path, *self.path.parents] if not os.path.lexists(p)]
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self._created_folders = missing[::-1]
        except FileExistsError:
            raise self._refuse(f"{self.path} exists and is not a folder") from None
        except OSError as e:
            raise self._refuse(f"cannot create {self.path}: {e.strerror or e}") from None
        try:
            self._fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as e:
            raise self._refuse(f"cannot open {self.path}: {e.strerror or e}") from None
        self._check_ancestors(held)
        self._lock()
        # Again, now that this folder is locked: a command that claimed an ancestor between the
        # first check and the lock (an idle ancestor keeps no lock file) is seen here, so the two
        # never both write (it refuses this folder, or this check refuses it).
        self._check_ancestors(held)
        try:
            plan = self._inspect(self._fd, self.path, self._record(self._lock_fd), 0)
            with interrupts.deferred():
                try:
                    self._execute(self._fd, plan)
                    self._make_staging()
                except OSError as e:
                    raise self._refuse(
                        f"cannot write to {self.path}: {e.strerror or e}"
                        + (f" ({e.filename})" if e.filename else "")
                    ) from None
        finally:
            while self._open_fds:
                with contextlib.suppress(OSError):
                    os.close(self._open_fds.pop())

    def _make_staging(self) -> None:
        """The command's private temporary folder (mode 0700), recorded in the lock first."""
        name = STAGING_PREFIX + secrets.token_hex(8)
        self._write_record(name)  # first: a killed command's temporary folder is recognised
        os.mkdir(name, 0o700, dir_fd=self._fd)
        self._staging_name = name
        self.staging = self.path / name

    # ---- committing -----------------------------------------------------------------------

    def _seal(self, dir_fd, where: Path, depth: int):
        """Syncs every staged file to disk, removes stray temporaries, and writes a manifest in
        each subfolder; returns (files in commit order, folders)."""
        files, folders = [], []
        for name in sorted(os.listdir(dir_fd)):
            mode = os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode
            if name.startswith(".") or not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                if stat.S_ISDIR(mode):
                    _remove_tree(dir_fd, name)
                else:
                    _unlink(name, dir_fd)  # a writer's leftover temporary: never committed
            elif stat.S_ISREG(mode):
                try:
                    fsync_file(name, dir_fd=dir_fd)
                except OSError as e:
                    raise _named(e, where / name) from e
                files.append(name)
            else:
                sub = os.open(name, _DIRECTORY, dir_fd=dir_fd)
                try:
                    sub_files, sub_folders = self._seal(sub, where / name, depth + 1)
                    self._write_manifest(sub, sub, where / name, sub_files, sub_folders)
                    os.fsync(sub)
                finally:
                    os.close(sub)
                folders.append(name)
        return _commit_order(files), folders

    def commit(self, keep=None) -> list:
        """Moves the staged files into the folder under their real names (see the module's
        description); returns the real paths of the top-level entries.

        Args:
            keep: a predicate on each staged file's path (an interrupted command keeps only the
                files it knows to be complete); None keeps everything.

        Raises:
            OSError: a file that cannot be synced (a full disk), naming its real name; the
                staging folder is then removed by ``close``.
        """
        if self.staging is None:
            raise RuntimeError(f"{self.path} is not claimed, or already committed")
        with interrupts.deferred():
            staging_fd = os.open(self._staging_name, _DIRECTORY, dir_fd=self._fd)
            try:
                if keep is not None:
                    self._drop(staging_fd, self.staging, keep)
                files, folders = self._seal(staging_fd, self.path, 0)
                self._write_manifest(staging_fd, self._fd, self.path, files, folders)
                for name in folders + files:
                    try:
                        os.stat(name, dir_fd=self._fd, follow_symlinks=False)
                    except FileNotFoundError:
                        pass
                    else:
                        raise self._refuse(
                            f"{self.path / name} appeared while the command ran: move it away, "
                            "and run the command again"
                        )
                    os.replace(name, name, src_dir_fd=staging_fd, dst_dir_fd=self._fd)
                os.fsync(self._fd)
            finally:
                os.close(staging_fd)
            _remove_tree(self._fd, self._staging_name)
            with contextlib.suppress(OSError):
                self._write_record(None)
            self._staging_name = None
            self.staging = None
            self.committed = True
        return [self.path / name for name in folders + files]

    def _drop(self, dir_fd, where: Path, keep) -> None:
        """Removes the staged files ``keep`` refuses (and the subfolders it empties)."""
        for name in os.listdir(dir_fd):
            mode = os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode
            if stat.S_ISDIR(mode):
                sub = os.open(name, _DIRECTORY, dir_fd=dir_fd)
                try:
                    self._drop(sub, where / name, keep)
                finally:
                    os.close(sub)
                with contextlib.suppress(OSError):
                    os.rmdir(name, dir_fd=dir_fd)  # an emptied subfolder goes
            elif not keep(where / name):
                _unlink(name, dir_fd)

    # ---- messages, clean-up -----------------------------------------------------------------

    def real_name(self, filename) -> str | None:
        """The real name of a staged path (for a message), or None if it is not staged here."""
        if filename is None or self.staging is None:
            return None
        text, prefix = os.fsdecode(filename), str(self.staging)
        if text == prefix:
            return str(self.path)
        if text.startswith(prefix + os.sep):
            return str(self.path / text[len(prefix) + 1 :])
        return None

    def newest_file(self) -> str | None:
        """The real name of the staged file written last (the one a writer that gave no name
        was writing when it failed), or None."""
        if self.staging is None:
            return None
        newest, when = None, -1
        for root, _, names in os.walk(self.staging):
            for name in names:
                with contextlib.suppress(OSError):
                    st = os.lstat(os.path.join(root, name))
                    if stat.S_ISREG(st.st_mode) and st.st_mtime_ns >= when:
                        newest, when = os.path.join(root, name), st.st_mtime_ns
        return self.real_name(newest)

    def close(self) -> None:
        """Removes the staging folder if the command did not commit, and releases the locks.
        A folder refused or left without a result loses what this command created in it (its
        lock file, the folder itself if it made it): a refusal leaves no trace."""
        with interrupts.deferred():
            if self._staging_name is not None and self._fd is not None:
                with contextlib.suppress(OSError):
                    _remove_tree(self._fd, self._staging_name)
                with contextlib.suppress(OSError):
                    self._write_record(None)
            if (self.committed or self._created_lock) and self._lock_fd is not None:
                # Still held, so no other command has it: a finished folder keeps no lock file,
                # a refused one loses the lock file this command created. (A command that opened
                # it meanwhile sees the name gone and retries: ``_lock``.)
                with contextlib.suppress(OSError):
                    if self._holds_lock_file():
                        _unlink(LOCK_FILE, self._fd)
            self._staging_name = None
            self.staging = None
            for fd in [self._lock_fd, *self._ancestor_fds, self._fd, *self._open_fds]:
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)  # closing a lock file releases its flock
            self._lock_fd = self._fd = None
            self._ancestor_fds, self._open_fds = [], []
            if not self.committed:
                for folder in reversed(self._created_folders):
                    with contextlib.suppress(OSError):
                        os.rmdir(folder)  # only if empty
            self._created_folders = []
