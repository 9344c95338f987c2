"""Small dense linear algebra on the per-frame path, without numpy.linalg's wrapper.

``np.linalg.solve`` and ``np.linalg.eigvalsh`` check their arguments, choose a type
signature and enter an ``errstate`` before they call the generalised ufunc that runs
LAPACK. On a 2 x 2 system that wrapper costs three to four times the call (14.8 against
3.4 µs, measured on the development machine), and every robot's EKF solves three systems
and takes two eigenvalue sets each frame. These functions call the same gufuncs on float64
arrays: the same LAPACK routines, so the same bits (the tests compare them with numpy's).
Where numpy no longer has its private ``_umath_linalg``, the public functions are used.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

try:  # numpy's own gufuncs behind np.linalg (numpy >= 1.8; private, hence the fallback)
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - a numpy without it takes the public functions
    _umath_linalg = None  # type: ignore[assignment]

__all__ = ["eigvalsh", "solve"]

FloatArray = NDArray[np.float64]


def solve(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.linalg.solve(a, b)`` for float64 ``a`` (n, n) and ``b`` (n,) or (n, k).

    Raises
    ------
    numpy.linalg.LinAlgError
        ``a`` is singular (as ``np.linalg.solve``).
    """
    if _umath_linalg is None:  # pragma: no cover
        return np.linalg.solve(a, b)
    gufunc = _umath_linalg.solve1 if b.ndim == 1 else _umath_linalg.solve
    try:
        with np.errstate(invalid="raise", over="ignore", divide="ignore", under="ignore"):
            out: FloatArray = gufunc(a, b, signature="dd->d")
    except FloatingPointError as exc:
        raise np.linalg.LinAlgError("Singular matrix") from exc
    return out


def eigvalsh(a: FloatArray) -> FloatArray:
    """``np.linalg.eigvalsh(a)`` for a float64 symmetric ``a`` (n, n): ascending eigenvalues.

    Raises
    ------
    numpy.linalg.LinAlgError
        The eigenvalues did not converge (as ``np.linalg.eigvalsh``).
    """
    if _umath_linalg is None:  # pragma: no cover
        return np.linalg.eigvalsh(a)
    try:
        with np.errstate(invalid="raise", over="ignore", divide="ignore", under="ignore"):
            out: FloatArray = _umath_linalg.eigvalsh_lo(a, signature="d->d")
    except FloatingPointError as exc:
        raise np.linalg.LinAlgError("Eigenvalues did not converge") from exc
    return out
