"""When a loop stops: the first failure among its statuses, then (batches) convergence."""

import numpy as np

from drake_ibvs import geometry
from drake_ibvs.conventions import Status


def first_failure(statuses) -> np.ndarray:
    """Each sample's first non-zero status code among ``statuses`` (a sequence of (B,) code
    arrays, in the loop's order: the IBVS law's, then the arm's), or 0 (B, float)."""
    status = np.array(geometry.values(statuses[0]), dtype=float)
    for codes in statuses[1:]:
        status = np.where(status != 0.0, status, geometry.values(codes))
    return status


def stop_status(failure, error_norms=None, thresholds=None) -> np.ndarray:
    """The status a plant freezes a sample on (B): its failure, or, given the error norms and the
    convergence thresholds (a batch that stops converged samples), ``CONVERGED`` where the error
    is at most the threshold and nothing failed."""
    status = np.array(failure, dtype=float)
    if error_norms is not None:
        status[(status == 0.0) & (error_norms <= thresholds)] = float(Status.CONVERGED)
    return status
