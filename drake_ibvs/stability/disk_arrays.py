"""Disk-backed arrays of a streamed sweep: unnamed temporary files mapped with ``np.memmap``,
filled, read and written ``_BLOCK`` rows at a time, their pages dropped from memory as they go
(``_release``), so that a sweep of any size keeps a bounded memory.

The sweep modules read the block size as ``disk_arrays._BLOCK`` (not a copy imported by name): one
assignment, a memory test's smaller block, changes it everywhere.
"""

import contextlib
import mmap
import tempfile
from pathlib import Path

import numpy as np

_BLOCK = 1 << 18  # rows handled at once when a streamed sweep's arrays are filled or read


def _release(array) -> None:
    """Drops a disk-backed array's pages from this process's memory (they are in the file and
    the page cache; read again when touched): a streamed sweep's memory stays bounded."""
    mapping = getattr(array, "_mmap", None)
    if mapping is not None and hasattr(mapping, "madvise") and hasattr(mmap, "MADV_DONTNEED"):
        with contextlib.suppress(OSError, ValueError):
            mapping.madvise(mmap.MADV_DONTNEED)


def _disk_array(folder, shape, dtype, fill=None) -> np.ndarray:
    """An array on an unnamed temporary file in ``folder`` (gone when the array is), filled with
    ``fill`` block by block (a new file reads as zeros)."""
    handle = tempfile.TemporaryFile(dir=folder)
    array = np.memmap(handle, dtype=dtype, mode="w+", shape=shape)
    handle.close()  # the mapping keeps the file
    rows = shape if isinstance(shape, int) else shape[0]
    if fill is not None and fill != 0:
        for start in range(0, rows, _BLOCK):
            array[start : start + _BLOCK] = fill
            _release(array)
    return array


def _savez_by_blocks(path: Path, arrays: dict) -> None:
    """``np.savez(path, **arrays)`` (the same file: stored, zip64, format 1.0 headers), written
    block by block, each disk-backed array released as it goes (a streamed sweep's points)."""
    import zipfile

    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        for key, array in arrays.items():
            with archive.open(f"{key}.npy", "w", force_zip64=True) as f:
                if not isinstance(array, np.memmap):
                    np.lib.format.write_array(f, np.asanyarray(array), allow_pickle=False)
                    continue
                header = np.lib.format.header_data_from_array_1_0(array)
                np.lib.format.write_array_header_1_0(f, header)
                for start in range(0, len(array), _BLOCK):
                    f.write(np.ascontiguousarray(array[start : start + _BLOCK]).tobytes("C"))
                    _release(array)
