"""controllers/_linalg.py: numpy's LAPACK gufuncs called directly give np.linalg's numbers, and a
singular matrix still raises np.linalg.LinAlgError."""

from __future__ import annotations

import numpy as np
import pytest

from controllers._linalg import eigvalsh, inv, solve


def test_the_same_numbers_as_numpy_linalg():
    rng = np.random.default_rng(0)
    for n in (2, 4, 6):
        M = rng.normal(size=(n, n))
        S = M @ M.T + np.eye(n)
        b = rng.normal(size=n)
        assert np.array_equal(solve(M, b), np.linalg.solve(M, b))
        assert np.array_equal(inv(M), np.linalg.inv(M))
        assert np.array_equal(eigvalsh(S), np.linalg.eigvalsh(S))


def test_a_singular_matrix_raises_numpys_error():
    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    with pytest.raises(np.linalg.LinAlgError), pytest.warns(RuntimeWarning):   # the gufunc's NaN warns
        solve(A, np.ones(2))
    with pytest.raises(np.linalg.LinAlgError), pytest.warns(RuntimeWarning):
        inv(A)
