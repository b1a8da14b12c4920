"""The manifest of an output folder (``.drake-ibvs.json``, with the tool's marker) and the clearing
of a previous command's results: the manifest read and checked, every entry inspected (anything
drake-ibvs did not write refuses the folder, before anything is deleted), the previous files
removed (completion markers first, the manifest last), and the new manifest written.

Only the standard library is used.
"""

import contextlib
import dataclasses
import json
import os
import stat
from pathlib import Path

from drake_ibvs.files.names import (
    LOCK_FILE,
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    MARKER,
    MAX_DEPTH,
    MAX_MANIFEST_BYTES,
    FolderError,
    is_known_file_name,
    is_known_folder_name,
)
from drake_ibvs.files.safe import (
    _DIRECTORY,
    _SAFE,
    _named,
    _read_small,
    _remove_tree,
    _unlink,
    kind_of,
    open_regular,
)
from drake_ibvs.version import __version__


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


class FolderContents:
    """The manifest half of ``OutputFolder`` (a base of it, not used alone): what the folder holds
    is checked and cleared before the command writes, and listed when it commits.

    It reads the folder's ``option``, ``command``, ``_refuse`` and the lock half's ``_hold`` and
    ``_in_use``, and adds each subfolder it opens to ``_open_fds``.
    """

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
