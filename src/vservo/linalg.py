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

try:  # the gufuncs behind numpy.linalg (private; present in numpy 1.x and 2.x)
    from numpy.linalg import _umath_linalg

    _gufunc_cholesky: Any = _umath_linalg.cholesky_lo
    _gufunc_solve1: Any = _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - another numpy
    _gufunc_cholesky = _gufunc_solve1 = None

#: Smallest ``lambda_min / lambda_max`` of ``J^T J`` (``r^2``) that :func:`solve_task_batch`'s
#: fast normal-equations path accepts (with ``(10 dls_ratio)^2`` if larger); below it the
#: SVD decides (and measures the rank).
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

    For a tall J (the usual case: 8 x 6 for four points) whose ``A = J^T J`` is certified
    well conditioned, ``r^2 > bound = max(FAST_RCOND, (10 dls_ratio)^2)``, by the Cholesky
    factor of ``A - bound trace(A) I`` (it exists only if ``lambda_min(A) > bound trace(A) >=
    bound lambda_max(A)``), the normal equations ``A x = J^T e`` give the same ``J^+ e`` at a
    fraction of the cost of the SVD; those rows return ``r = sqrt(bound)``, the bound
    certified (``r`` is below the true ratio). The SVD decides, and measures ``r``, for the
    other rows. Each row's numbers depend on that row alone (not on the batch).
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
        bound = max(FAST_RCOND, (10.0 * dls_ratio) ** 2)  # on r^2 = lambda_min / lambda_max
        # A - bound trace(A) I positive definite (its Cholesky factor exists) proves
        # lambda_min > bound trace(A) >= bound lambda_max: r^2 > bound, full rank, outside
        # the damped region. Computed for every row alike, so that a row's bits do not
        # depend on the others.
        shift = bound * np.einsum("bii->b", A)
        with np.errstate(invalid="ignore"):  # rows not certified: NaN, decided below
            certified = np.isfinite(_cholesky_or_nan(A - shift[:, None, None] * _eye(n)))
            x_fast = _solve_or_nan(A, (Jt @ e[:, :, None])[:, :, 0])
        r_est = np.full(B, math.sqrt(bound))
        fast = certified[:, -1, -1]
        if fast.all():
            return x_fast, r_est
    x = np.empty((B, n))
    ratio = np.empty(B)
    todo = np.ones(B, dtype=bool)
    if fast is not None and x_fast is not None and r_est is not None:
        x[fast] = x_fast[fast]
        ratio[fast] = r_est[fast]
        todo = ~fast
    x[todo], ratio[todo] = _solve_svd(J[todo], e[todo], rcond, dls_ratio, dls_max)
    return x, ratio


_EYES: dict[int, Array] = {}


def _eye(n: int) -> Array:
    """The n x n identity, made once."""
    eye = _EYES.get(n)
    if eye is None:
        eye = _EYES[n] = np.eye(n)
        eye.setflags(write=False)
    return eye


def _cholesky_or_nan(A: Array) -> Array:
    """Lower Cholesky factors (B, n, n) of the matrices ``A``; NaN where one is not positive
    definite.

    numpy's own kernels (the gufuncs behind :func:`numpy.linalg.cholesky` and
    :func:`numpy.linalg.solve`, here and in :func:`_solve_or_nan`) without the wrappers'
    per-call checks, which cost more than the work on a 6 x 6 matrix; where numpy does not
    expose them, the public functions row by row.
    """
    if _gufunc_cholesky is not None:
        out: Array = _gufunc_cholesky(A, signature="d->d")
        return out
    return np.array([_or_nan(np.linalg.cholesky, a) for a in A])


def _solve_or_nan(A: Array, b: Array) -> Array:
    """Solutions (B, n) of ``A_k x_k = b_k``; NaN where ``A_k`` is singular."""
    if _gufunc_solve1 is not None:
        out: Array = _gufunc_solve1(A, b, signature="dd->d")
        return out
    return np.array([_or_nan(np.linalg.solve, a, v) for a, v in zip(A, b, strict=True)])


def _or_nan(f: Any, a: Array, *more: Array) -> Array:
    try:
        return np.asarray(f(a, *more), dtype=float)
    except np.linalg.LinAlgError:
        return np.full(np.shape(more[0]) if more else np.shape(a), np.nan)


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
