"""Damped least squares: the one solver of ``J x = e`` used by every law, tracker and loop.

``solve_task`` serves the servo loops (:mod:`vservo.sim.run`, :mod:`vservo.hardware.experiment`),
the fast scheme's Gauss-Newton steps (:mod:`vservo.control.fast`) and Cartesian tracking.
:func:`solve_task_batch` solves a stack of tasks (the lockstep loop of
:mod:`vservo.sim.lockstep`); :func:`solve_task` is the same code for one task. Pure numpy.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

try:  # the inversion gufunc of numpy.linalg (private, present in numpy 1.x and 2.x)
    from numpy.linalg import _umath_linalg

    _gufunc_inv: Any = _umath_linalg.inv
except (ImportError, AttributeError):  # pragma: no cover - another numpy
    _gufunc_inv = None

#: Reciprocal condition number estimate of ``J^T J`` above which :func:`solve_task_batch`
#: takes the fast normal-equations path; below it the SVD decides (and measures the rank).
FAST_RCOND = 1e-10


#: Below this ``sigma_min / sigma_max`` the pseudo-inverse is damped automatically
#: (variable damped least squares, Nakamura & Hanafusa 1986; Chiaverini 1997).
DLS_RATIO = 1e-5
#: Largest automatic damping, relative to ``sigma_max`` (reached when J loses rank).
DLS_MAX = 0.05


def solve_task(
    J: Array,
    e: Array,
    damping: float,
    rcond: float,
    *,
    dls_ratio: float = DLS_RATIO,
    dls_max: float = DLS_MAX,
) -> tuple[Array, float]:
    """``x = J^+ e`` (n,) for one task ``J`` (m, n), ``e`` (m,): :func:`solve_task_batch` of one.

    Returns ``(x, r)``; see :func:`solve_task_batch`.
    """
    x, r = solve_task_batch(J[None], e[None], damping, rcond, dls_ratio=dls_ratio, dls_max=dls_max)
    return x[0], float(r[0])


def solve_task_batch(
    J: Array,
    e: Array,
    damping: float,
    rcond: float,
    *,
    dls_ratio: float = DLS_RATIO,
    dls_max: float = DLS_MAX,
) -> tuple[Array, Array]:
    """``x_b = J_b^+ e_b`` for a stack of tasks ``J`` (B, m, n), ``e`` (B, m): ``(x (B, n), r (B,))``.

    * ``damping`` mu > 0: ``x = (J^T J + mu^2 I)^-1 J^T e`` (or ``J^T (J J^T + mu^2 I)^-1 e``),
      ``r = inf``;
    * ``damping == 0``: the pseudo-inverse while ``r = sigma_min / sigma_max >= dls_ratio``;
      below, the variable damping ``mu^2 = (1 - (r / dls_ratio)^2) (dls_max sigma_max)^2``
      (zero at the border of the region, ``dls_max sigma_max`` at rank loss), so the joint
      rates stay bounded near a singularity.

    ``x_b`` is NaN when ``r_b < rcond`` without constant damping: the task has lost rank and
    the caller reports ``singular``.

    For a tall, well-conditioned J (the usual case: 8 x 6 for four points) the normal
    equations are solved with the inverse of ``A = J^T J``, which also gives the bound
    ``rc = 1 / (trace(A) trace(A^-1)) <= r^2`` (``r^2 / n^2 <= rc``): rows with ``rc`` above
    ``(10 dls_ratio)^2`` (and :data:`FAST_RCOND`) are surely full rank and outside the damped
    region, and get the same ``J^+ e`` at a fraction of the cost of the SVD, which decides
    (and measures the rank) for the other rows. Each row's numbers depend on that row alone
    (not on the batch).
    """
    B, m, n = J.shape
    if damping > 0.0:
        mu2 = damping * damping
        Jt = J.transpose(0, 2, 1)
        if m >= n:
            x = np.linalg.solve(Jt @ J + mu2 * np.eye(n), Jt @ e[:, :, None])[:, :, 0]
        else:
            x = (Jt @ np.linalg.solve(J @ Jt + mu2 * np.eye(m), e[:, :, None]))[:, :, 0]
        return np.asarray(x, dtype=float), np.full(B, math.inf)
    x_fast = r_est = fast = None
    if m >= n:
        Jt = np.ascontiguousarray(J.transpose(0, 2, 1))  # numpy's fast matmul path
        A = Jt @ J
        with np.errstate(invalid="ignore", divide="ignore"):  # singular rows: NaN, decided below
            Ainv = _inverse_or_nan(A)
            # trace(A) >= lambda_max and trace(A^-1) >= 1 / lambda_min (A symmetric positive
            # definite), so rc <= (sigma_min / sigma_max)^2 = r^2: a safe bound.
            rc = 1.0 / np.einsum("bii,bjj->b", A, Ainv)
            r_est = np.sqrt(rc)
        threshold = max(FAST_RCOND, (10.0 * dls_ratio) ** 2)
        # Computed for every row alike, so that a row's bits do not depend on the others.
        x_fast = np.einsum("bij,bj->bi", Ainv, (Jt @ e[:, :, None])[:, :, 0])
        if rc.min() > threshold:
            return x_fast, r_est
        fast = rc > threshold
    x = np.empty((B, n))
    ratio = np.empty(B)
    todo = np.ones(B, dtype=bool)
    if fast is not None and x_fast is not None and r_est is not None:
        x[fast] = x_fast[fast]
        ratio[fast] = r_est[fast]
        todo = ~fast
    x[todo], ratio[todo] = _solve_svd(J[todo], e[todo], rcond, dls_ratio, dls_max)
    return x, ratio


def _inverse_or_nan(A: Array) -> Array:
    """Inverses (B, n, n) of the matrices ``A``; NaN rows where one is singular.

    numpy's own inversion kernel (the gufunc behind :func:`numpy.linalg.inv`) without the
    wrapper's per-call checks, which cost twice the inversion of a 6 x 6 matrix; where numpy
    does not expose it, :func:`numpy.linalg.inv` row by row.
    """
    if _gufunc_inv is not None:  # a singular row: NaN (and numpy's "invalid" flag)
        out: Array = _gufunc_inv(A, signature="d->d")
        return out
    try:
        return np.asarray(np.linalg.inv(A), dtype=float)
    except np.linalg.LinAlgError:
        return np.array([_inverse_row(a) for a in A])


def _inverse_row(a: Array) -> Array:
    try:
        return np.asarray(np.linalg.inv(a), dtype=float)
    except np.linalg.LinAlgError:
        return np.full_like(a, np.nan)


def _solve_svd(
    J: Array, e: Array, rcond: float, dls_ratio: float, dls_max: float
) -> tuple[Array, Array]:
    """The SVD branch of :func:`solve_task_batch` for rows ``J`` (k, m, n), ``e`` (k, m)."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s0, s_last = s[:, 0], s[:, -1]
    with np.errstate(all="ignore"):
        ratio = np.where(s0 > 0, s_last / s0, 0.0)
        Ute = (U.transpose(0, 2, 1) @ e[:, :, None])[:, :, 0]
        mu2 = np.where(
            ratio >= dls_ratio, 0.0, (1.0 - (ratio / dls_ratio) ** 2) * (dls_max * s0) ** 2
        )
        plain = (Vt.transpose(0, 2, 1) @ (Ute / s)[:, :, None])[:, :, 0]
        damped = (Vt.transpose(0, 2, 1) @ (Ute * (s / (s * s + mu2[:, None])))[:, :, None])[:, :, 0]
    x = np.where((ratio >= dls_ratio)[:, None], plain, damped)
    x[ratio < rcond] = np.nan
    return x, ratio


def solve_task_absolute(
    J: Array, e: Array, *, eps: float, lambda_max: float
) -> tuple[Array, float]:
    """The variant of :func:`solve_task` whose damping is set by the *absolute* smallest
    singular value (Cartesian tracking, where the task's units are fixed: m and rad).

    ``x = J^T (J J^T + lambda^2 I)^-1 e`` with ``lambda^2 = lambda_max^2 (1 - (sigma_min /
    eps)^2)`` below ``sigma_min = eps`` and 0 above (Nakamura & Hanafusa 1986), computed from
    the SVD. Returns ``(x, sigma_min)``.
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smin = float(s[-1])
    mu2 = lambda_max**2 * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    return _damped(U, s, Vt, e, mu2), smin


def _damped(U: Array, s: Array, Vt: Array, e: Array, mu2: float) -> Array:
    """``V diag(s / (s^2 + mu^2)) U^T e``: the damped pseudo-inverse from a thin SVD."""
    return np.asarray(Vt.T @ ((U.T @ e) * (s / (s * s + mu2))), dtype=float)
