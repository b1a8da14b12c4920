"""Scalar helpers that work on floats and on ``AutoDiffXd`` alike (so the systems convert)."""

import math

import numpy as np
import pydrake.math as drake_math
from pydrake.autodiffutils import AutoDiffXd


def is_float_array(a) -> bool:
    """Whether an array holds floats (not AutoDiffXd objects)."""
    return np.asarray(a).dtype != object


def sqrt(x):
    """sqrt for a float or an AutoDiffXd scalar."""
    return math.sqrt(x) if isinstance(x, float) else drake_math.sqrt(x)


def sin(x):
    return math.sin(x) if isinstance(x, float) else drake_math.sin(x)


def cos(x):
    return math.cos(x) if isinstance(x, float) else drake_math.cos(x)


def scalar_value(x) -> float:
    """The float value of a float or an AutoDiffXd scalar."""
    return x.value() if isinstance(x, AutoDiffXd) else float(x)


def values(a) -> np.ndarray:
    """The float values of a float array or of an object array of AutoDiffXd."""
    a = np.asarray(a)
    return a if a.dtype != object else np.vectorize(scalar_value, otypes=[float])(a)


def batch_rows(a) -> np.ndarray:
    """The components of a batch ``a`` (B, ...) as a contiguous (..., B) array, whose rows are the
    batch forms' per-component arrays: a view, without a copy, when ``a`` is the transpose of
    such an array (as the batch forms return), else a copy."""
    a = np.asarray(a, dtype=float)
    # transpose, not moveaxis: the same view at a fraction of the call's cost (small batches).
    return np.ascontiguousarray(a.transpose((*range(1, a.ndim), 0)))
