"""Output folders and files that are never a weapon: the tool deletes or replaces only what it can
prove it wrote, never follows a symbolic link, never blocks on a FIFO, never leaves a cut file.

- ``files.folder``: ``OutputFolder``, an output folder claimed by one command (created, locked,
  checked, emptied of the previous results, written through a private temporary folder, committed
  by renames);
- ``files.lock``: its lock file, its ancestors' and its subfolders';
- ``files.contents``: its manifest (with the tool's marker) and the clearing of a previous run;
- ``files.safe``: one file opened (``O_NOFOLLOW``, ``O_NONBLOCK``, then ``fstat``) or written
  atomically (a temporary name, ``fsync``, a rename) anywhere;
- ``files.names``: the names drake-ibvs writes, and the refusal (``FolderError``).

The names imported below are the package's API (import them from ``drake_ibvs.files``); each is
documented where it is defined, so that a docstring's ``Raises: FolderError`` has one target.

Only the standard library is used (and ``interrupts``).
"""

from drake_ibvs.files.contents import manifest as manifest
from drake_ibvs.files.folder import OutputFolder as OutputFolder
from drake_ibvs.files.names import COMPLETION_MARKERS as COMPLETION_MARKERS
from drake_ibvs.files.names import FILE_NAMES as FILE_NAMES
from drake_ibvs.files.names import LOCK_FILE as LOCK_FILE
from drake_ibvs.files.names import MANIFEST_FILE as MANIFEST_FILE
from drake_ibvs.files.names import MANIFEST_FORMAT as MANIFEST_FORMAT
from drake_ibvs.files.names import MARKER as MARKER
from drake_ibvs.files.names import MAX_DEPTH as MAX_DEPTH
from drake_ibvs.files.names import MAX_MANIFEST_BYTES as MAX_MANIFEST_BYTES
from drake_ibvs.files.names import STAGING_PREFIX as STAGING_PREFIX
from drake_ibvs.files.names import FolderError as FolderError
from drake_ibvs.files.names import is_known_file_name as is_known_file_name
from drake_ibvs.files.names import is_known_folder_name as is_known_folder_name
from drake_ibvs.files.safe import fsync_file as fsync_file
from drake_ibvs.files.safe import fsync_folder as fsync_folder
from drake_ibvs.files.safe import kind_of as kind_of
from drake_ibvs.files.safe import open_regular as open_regular
from drake_ibvs.files.safe import write_atomically as write_atomically
from drake_ibvs.files.safe import write_text_atomically as write_text_atomically
