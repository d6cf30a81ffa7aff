"""Argument checks shared by the whole package.

Every public function validates its inputs early and raises an error that names
the argument, what was expected and what was received.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def as_vector(value: ArrayLike, name: str, n: int | None = None, *, finite: bool = True
              ) -> NDArray[np.float64]:
    """Return ``value`` as a 1-D float array, checking its length and finiteness."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric vector, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a vector, got an array of shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} must have length {n}, got length {arr.shape[0]}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def as_matrix(value: ArrayLike, name: str, shape: tuple[int | None, int | None] | None = None,
              *, finite: bool = True) -> NDArray[np.float64]:
    """Return ``value`` as a 2-D float array, checking its shape and finiteness."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got an array of shape {arr.shape}")
    if shape is not None:
        for axis, want in enumerate(shape):
            if want is not None and arr.shape[axis] != want:
                raise ValueError(
                    f"{name} must have shape {tuple('*' if s is None else s for s in shape)}, "
                    f"got {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def as_weight(value: ArrayLike, name: str, n: int, *, definite: bool) -> NDArray[np.float64]:
    """A symmetric weight matrix of size ``n``; scalars and vectors become diagonals.

    ``definite=True`` requires positive definiteness, otherwise semidefiniteness.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1:
        arr = np.diag(as_vector(arr, name, n))
    arr = as_matrix(arr, name, (n, n))
    if not np.allclose(arr, arr.T, atol=1e-10 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{name} must be symmetric")
    arr = 0.5 * (arr + arr.T)
    lam = np.linalg.eigvalsh(arr).min()
    if definite and lam <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {lam:.3g})")
    if not definite and lam < -1e-10 * max(1.0, np.abs(arr).max()):
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue {lam:.3g})")
    return arr


def positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    """A finite positive scalar."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number, got {value!r}") from exc
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return v


def finite_array(a: NDArray[np.float64]) -> bool:
    """Whether every entry of the float array ``a`` is finite (for per-step checks)."""
    # One reduction instead of isfinite().all(): a sum of finite numbers is finite unless it
    # overflows, and that rare case falls through to the exact check.
    s = float(a.sum())
    if s == s and s not in (np.inf, -np.inf):
        return True
    return bool(np.isfinite(a).all())
