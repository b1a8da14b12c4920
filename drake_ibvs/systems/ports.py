"""The layout of a batch on a Drake vector port: B samples' vectors, component-major.

A port of a block built for B samples carries each component for every sample in turn: ``X_WC``
is ``(qw of every sample, qx of every sample, ..., pz of every sample)`` (7B), a (7, B) array
read row by row. It is the layout the batch forms of the geometry compute in (a (width, B) array
whose rows are per-component arrays), so nothing is transposed between systems; for B = 1 it is
the single vector itself.
"""

import numpy as np

from drake_ibvs.geometry.scalars import batch_rows


def to_batch(vector, width: int) -> np.ndarray:
    """The (B, width) view of a component-major port vector (width x B values)."""
    if not isinstance(vector, np.ndarray):
        vector = np.asarray(vector)
    return vector.reshape(width, -1).T


def from_batch(a) -> np.ndarray:
    """The component-major port vector of a batch (B, ...) (a view when ``a`` is laid out so);
    object (AutoDiffXd) arrays keep their type."""
    if not isinstance(a, np.ndarray):
        a = np.asarray(a)
    if len(a) == 1:  # one sample: its own vector
        return a.reshape(-1)
    if a.dtype == object:
        return np.ascontiguousarray(a.transpose((*range(1, a.ndim), 0))).reshape(-1)
    return batch_rows(a).reshape(-1)


def explained_sample(stopped, sample: int | None = None) -> int | None:
    """The sample a block's ``failure_reason`` explains, given which samples it stops (a mask,
    B): ``sample`` when it is stopped, or by default the first stopped sample; None for none."""
    stopped = np.asarray(stopped, dtype=bool)
    if sample is not None:
        return int(sample) if stopped[sample] else None
    index = np.flatnonzero(stopped)
    return int(index[0]) if len(index) else None
