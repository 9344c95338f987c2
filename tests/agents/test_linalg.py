"""agents.linalg: numpy.linalg's LAPACK gufuncs called directly give numpy's bits."""

from __future__ import annotations

import numpy as np
import pytest

from agents.linalg import eigvalsh, solve


def _spd(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n) * rng.uniform(1e-6, 1.0)


@pytest.mark.parametrize("n", [2, 4])
def test_solve_and_eigvalsh_are_numpys_to_the_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(200):
        a = _spd(rng, n)
        b1, b2 = rng.normal(size=n), rng.normal(size=(n, 4))
        assert np.array_equal(solve(a, b1), np.linalg.solve(a, b1))
        assert np.array_equal(solve(a, b2), np.linalg.solve(a, b2))
        assert np.array_equal(eigvalsh(a), np.linalg.eigvalsh(a))


def test_a_singular_system_raises_as_numpys_does() -> None:
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        solve(np.zeros((2, 2)), np.ones(2))
    # NaN in is NaN out, not an error, as with numpy.
    a = np.array([[np.nan, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(solve(a, np.ones(2)), np.linalg.solve(a, np.ones(2)))
