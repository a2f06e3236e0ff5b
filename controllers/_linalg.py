"""np.linalg.solve, inv and eigvalsh for the small systems a law solves at every step.

On 2 x 2 to 6 x 6 float matrices numpy's wrappers (type checks, an errstate context) cost several
times the LAPACK call they make; these call the same gufuncs directly, so the numbers are the
same. A singular matrix still raises numpy's LinAlgError: the gufunc then returns NaN, and the
call is repeated through numpy for its error.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.linalg import _umath_linalg as _gufuncs


def solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b, for a float matrix A and vector b: np.linalg.solve(A, b)."""
    x = _gufuncs.solve1(A, b)
    return np.linalg.solve(A, b) if math.isnan(x.item(0)) else x


def inv(A: np.ndarray) -> np.ndarray:
    """A^-1 for a float matrix A: np.linalg.inv(A)."""
    X = _gufuncs.inv(A)
    return np.linalg.inv(A) if math.isnan(X.item(0)) else X


def eigvalsh(A: np.ndarray) -> np.ndarray:
    """The eigenvalues of a symmetric float matrix, ascending (its lower triangle): np.linalg.eigvalsh(A)."""
    return _gufuncs.eigvalsh_lo(A)
