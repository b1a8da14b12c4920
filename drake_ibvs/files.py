"""Output folders and files that are never a weapon: the tool deletes or replaces only what it can
prove it wrote, never follows a symbolic link, never blocks on a FIFO, never leaves a cut file.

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

``write_atomically`` writes one file anywhere the same way: a fresh temporary name (``mkstemp``:
exclusive, never a planted link), written, ``fsync``-ed, renamed; on failure the temporary is
removed and the ``OSError`` names the real file. It refuses to replace anything but a regular file.

Only the standard library is used (and ``interrupts``).
"""

import contextlib
import dataclasses
import errno
import fcntl
import json
import os
import re
import secrets
import stat
import tempfile
from pathlib import Path

from drake_ibvs import interrupts
from drake_ibvs.version import __version__

LOCK_FILE = ".drake-ibvs.lock"
MANIFEST_FILE = ".drake-ibvs.json"
STAGING_PREFIX = ".drake-ibvs.staging-"
MARKER = "drake-ibvs"  # the manifest's "written_by"
MANIFEST_FORMAT = 1
MAX_MANIFEST_BYTES = 1 << 20
MAX_DEPTH = 4  # subfolders of subfolders: the deepest drake-ibvs writes is 1
# Renamed last, removed first: their presence marks a complete result.
COMPLETION_MARKERS = (
    "linearization.json",
    "certificate.json",
    "sweep.json",
    "reproduce.json",
    "analysis.json",
    "summary.json",
)

# The names drake-ibvs writes in an output folder (each pattern matches a whole name).
_NAME = r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}"  # a scenario's name (scenarios.validate)
_FIGURE = r"\.(?:png|svg|pdf)"
_RUN_FIGURES = "run|feature_errors|error_norm|twist|pose|jacobian_condition|camera_path|joints"
_ANALYSIS_FIGURES = (
    "poles_and_gains|max_stable_gain_vs_latency|condition_[a-z0-9_]+|spectral_radius_along_case2"
    "|points_noise"
)
FILE_NAMES = {
    "a run's files": rf"scenario\.yaml|trajectory\.csv|summary\.json|(?:{_RUN_FIGURES}){_FIGURE}",
    "a comparison's figures": rf"{_NAME}_(?:errors|image_trajectories|error_norms){_FIGURE}",
    "a linearisation": r"linearization\.json",
    "a certificate": rf"certificate\.json|certificate_[a-z0-9_]+{_FIGURE}",
    "a sweep's files": r"(?:sweep|sweep_[a-z0-9_]+|interrupted_sweep)\.(?:csv|npz|json|png|svg|pdf)",
    "the reports": r"report\.md|reproduce\.json|analysis\.json|basins_6d(?:_noisy)?\.json",
    "the analysis's figures": rf"(?:{_ANALYSIS_FIGURES}){_FIGURE}",
    "an example scenario": rf"{_NAME}\.scenario\.yaml",
    "a rendered frame": r"frame_[0-9]{4,}_[a-z]+\.png",
    "a Meshcat replay": rf"{_NAME}\.html",
}
_KNOWN_FILE = re.compile("|".join(f"(?:{pattern})" for pattern in FILE_NAMES.values()))
_KNOWN_FOLDER = re.compile(_NAME)  # a run of a comparison, basins_6d_examples, frames
_STAGING = re.compile(re.escape(STAGING_PREFIX) + r"[0-9a-f]{8,32}")

_SAFE = os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
_DIRECTORY = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC


def is_known_file_name(name: str) -> bool:
    """Whether ``name`` is one drake-ibvs writes in an output folder (``FILE_NAMES``)."""
    return isinstance(name, str) and _KNOWN_FILE.fullmatch(name) is not None


def is_known_folder_name(name: str) -> bool:
    """Whether ``name`` is one drake-ibvs gives a subfolder of an output folder."""
    return isinstance(name, str) and _KNOWN_FOLDER.fullmatch(name) is not None


class FolderError(ValueError):
    """An output folder (or file) the command refuses; ``field`` is the option (``--out``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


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


def _plain_names(value) -> bool:
    """Whether ``value`` is a list of plain entry names (no path, no ``..``, no NUL)."""
    return isinstance(value, list) and all(
        isinstance(name, str)
        and 0 < len(name) <= 255
        and name not in (".", "..")
        and "/" not in name
        and "\x00" not in name
        for name in value
    )


def _commit_order(names) -> list:
    """Completion markers last (in ``COMPLETION_MARKERS`` order), the others by name."""
    return sorted(
        names,
        key=lambda n: (
            n in COMPLETION_MARKERS,
            COMPLETION_MARKERS.index(n) if n in COMPLETION_MARKERS else 0,
            n,
        ),
    )


def manifest(files, folders, command: str = "") -> dict:
    """The manifest of a folder drake-ibvs wrote: its marker, the files (in the order they were
    renamed into place, completion markers last) and the subfolders."""
    return {
        "written_by": MARKER,
        "format": MANIFEST_FORMAT,
        "version": __version__,
        "command": command,
        "files": list(files),
        "folders": list(folders),
    }


@dataclasses.dataclass
class _Plan:
    """What cleaning a folder removes: files (in this order), subfolders, temporary trees."""

    files: list = dataclasses.field(default_factory=list)
    folders: list = dataclasses.field(default_factory=list)  # (name, fd, lock fd or None, _Plan)
    trees: list = dataclasses.field(default_factory=list)
    manifest: bool = False


class OutputFolder:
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

    def _read_manifest(self, dir_fd, where: Path) -> dict | None:
        """The folder's manifest (None without one); one that is not drake-ibvs's, or not a
        regular file, refuses the folder."""
        path = where / MANIFEST_FILE
        try:
            fd = open_regular(MANIFEST_FILE, os.O_RDONLY, dir_fd=dir_fd)
        except FileNotFoundError:
            return None
        except OSError as e:
            raise self._refuse(
                f"{path} {e.strerror}, not a drake-ibvs manifest: move it away, or pick another "
                f"{self.option}"
            ) from None
        try:
            data = _read_small(fd, MAX_MANIFEST_BYTES)
        finally:
            os.close(fd)
        why = None
        try:
            content = json.loads(data) if len(data) <= MAX_MANIFEST_BYTES else None
        except ValueError:
            content = None
        if not isinstance(content, dict) or content.get("written_by") != MARKER:
            why = "not a drake-ibvs manifest"
        elif content.get("format") != MANIFEST_FORMAT:
            why = f"a manifest of another format ({content.get('format')!r})"
        elif not _plain_names(content.get("files")) or not _plain_names(content.get("folders")):
            why = "a manifest whose files or folders are not lists of plain names"
        if why:
            raise self._refuse(f"{path} is {why}: move it away, or pick another {self.option}")
        return content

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

    def _unexpected(self, dir_fd, where: Path, name: str, mode: int, content) -> FolderError:
        path = where / name
        kind = kind_of(mode)
        listed = content is not None and name in content["files"] + content["folders"]
        if stat.S_ISDIR(mode) and self._in_use(dir_fd, name):
            reason = "is in use by another drake-ibvs command (wait for it, or"
            return self._refuse(f"{path} {reason} pick another {self.option})")
        if listed and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
            reason = f"is {kind}: drake-ibvs writes regular files and folders only"
        elif listed:
            reason = f"is {kind} whose name drake-ibvs never writes (yet {MANIFEST_FILE} lists it)"
        elif content is None:
            reason = f"is {kind} drake-ibvs did not write (the folder has no {MANIFEST_FILE})"
        else:
            reason = f"is {kind} drake-ibvs did not write (its {MANIFEST_FILE} does not list it)"
        return self._refuse(f"{path} {reason}: move it away, or pick another {self.option}")

    def _inspect(self, dir_fd, where: Path, staging: str | None, depth: int) -> _Plan:
        """What cleaning the folder removes; refuses anything drake-ibvs did not write."""
        content = self._read_manifest(dir_fd, where)
        files = content["files"] if content else []
        folders = content["folders"] if content else []
        plan = _Plan(manifest=content is not None)
        names = sorted(os.listdir(dir_fd))
        for name in names:
            if name in (LOCK_FILE, MANIFEST_FILE):
                continue
            mode = os.stat(name, dir_fd=dir_fd, follow_symlinks=False).st_mode
            if name == staging and stat.S_ISDIR(mode):
                plan.trees.append(name)
            elif name in files and stat.S_ISREG(mode) and is_known_file_name(name):
                continue
            elif (
                name in folders
                and stat.S_ISDIR(mode)
                and is_known_folder_name(name)
                and depth < MAX_DEPTH
            ):
                sub = os.open(name, _DIRECTORY, dir_fd=dir_fd)
                self._open_fds.append(sub)
                lock_fd, recorded = self._hold(sub, where / name)
                plan.folders.append(
                    (name, sub, lock_fd, self._inspect(sub, where / name, recorded, depth + 1))
                )
            else:
                raise self._unexpected(dir_fd, where, name, mode, content)
        present = set(names)  # (the lock and the manifest are never among a manifest's files)
        plan.files = [n for n in reversed(files) if n in present and is_known_file_name(n)]
        return plan

    def _execute(self, dir_fd, plan: _Plan) -> None:
        """Removes what ``plan`` lists: files (completion markers first), subfolders, the
        temporary trees of killed commands, and the manifest last."""
        for name in plan.files:
            _unlink(name, dir_fd)
        for name, sub, lock_fd, sub_plan in plan.folders:
            self._execute(sub, sub_plan)
            if lock_fd is not None:
                _unlink(LOCK_FILE, sub)
            with contextlib.suppress(OSError):
                os.rmdir(name, dir_fd=dir_fd)
        for name in plan.trees:
            _remove_tree(dir_fd, name)
        if plan.manifest:
            _unlink(MANIFEST_FILE, dir_fd)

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

    def _write_manifest(self, source_fd, target_fd, where: Path, files, folders) -> None:
        """Writes the manifest as a temporary in ``source_fd`` (the staging folder), then renames
        it into ``target_fd``."""
        temporary = f"{MANIFEST_FILE}.partial"
        data = (json.dumps(manifest(files, folders, self.command), indent=2) + "\n").encode()
        try:
            fd = os.open(
                temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _SAFE, 0o644, dir_fd=source_fd
            )
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view) :]
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(temporary, MANIFEST_FILE, src_dir_fd=source_fd, dst_dir_fd=target_fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.unlink(temporary, dir_fd=source_fd)
            raise _named(e, where / MANIFEST_FILE) from e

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

    def _holds_lock_file(self) -> bool:
        """Whether the folder's lock file is still the file this command locked."""
        now = os.stat(LOCK_FILE, dir_fd=self._fd, follow_symlinks=False)
        return (now.st_dev, now.st_ino) == self.lock_identity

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
