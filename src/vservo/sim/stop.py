"""Stop rules of a servo loop: when a run ends, and with which :class:`Status`.

The rules are checked once per image, after the image's pixel error is known
(:meth:`StopMonitor.observe`), in this order:

1. **tolerance and settle window**: the 2-norm of the stacked noise-free pixel error below
   ``tolerance_px`` starts (or continues) the settle window; when the error has stayed below
   the tolerance for ``settle_s`` seconds the run ends ``converged``, with convergence time
   the *first* instant of that stretch and ``steps`` the control updates applied before it.
   An error at or above the tolerance forgets the crossing;
2. **divergence**: an error above ``diverge_factor`` times the initial one (at least the
   tolerance) ends it ``diverged``;
3. **no progress** (off unless ``no_progress_images`` is set): when the error, above the
   tolerance, has not improved by ``no_progress_min_px`` on the best error so far within
   ``no_progress_images`` images, the run ends ``no_progress``: a bounded number of images
   on a plant that cannot get closer (a robot's motion grid, a limit cycle);
4. **open-loop end**: a controller that has issued all it will (``finished_by``) while the
   robot stands still ends it ``stopped`` when the error is above the tolerance;
5. **max time**: at ``max_time_s`` the run ends ``timeout``, or ``converged`` when the error
   is below the tolerance since a crossing (the run's end cutting the window short).

The same rules serve the simulator (:mod:`vservo.sim.run`) and the robot experiment
(:mod:`vservo.hardware.experiment`), one image at a time. :class:`StopRun` is the exception
the loop's parts raise to end a run with a status and a message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vservo.errors import InputError
from vservo.sim.result import Status

Array = NDArray[np.float64]

#: Default settle window, in control periods, after the first crossing of the tolerance.
SETTLE_STEPS = 10
#: Default growth of the pixel error (times the initial error) taken as divergence.
DIVERGE_FACTOR = 100.0


class StopRun(Exception):
    """End the run now with ``status``; ``message`` says why (which point, joint, when)."""

    def __init__(self, status: Status, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class StopRules:
    """When a run ends (module docstring). Immutable.

    Attributes
    ----------
    tolerance_px:
        Convergence threshold on the 2-norm of the stacked pixel error (px).
    settle_s:
        How long (s) the error must stay below the tolerance after the first crossing.
    max_time_s:
        Longest run (s).
    diverge_factor:
        Error growth (times the initial pixel error, at least the tolerance) that ends the
        run ``diverged``.
    no_progress_images:
        Window (images) of the no-progress rule; None: the rule is off (the simulator's
        default, so that results do not change).
    no_progress_min_px:
        Smallest improvement (px) of the best error that counts as progress (>= 0).
    """

    tolerance_px: float
    settle_s: float
    max_time_s: float
    diverge_factor: float = DIVERGE_FACTOR
    no_progress_images: int | None = None
    no_progress_min_px: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tolerance_px", "max_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be > 0, got {v!r}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise InputError(f"settle_s must be >= 0, got {self.settle_s!r}")
        if not self.diverge_factor > 0:
            raise InputError(f"diverge_factor must be > 0, got {self.diverge_factor!r}")
        n = self.no_progress_images
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise InputError(f"no_progress_images must be an integer >= 1, got {n!r}")
        if not (math.isfinite(self.no_progress_min_px) and self.no_progress_min_px >= 0):
            raise InputError(f"no_progress_min_px must be >= 0, got {self.no_progress_min_px!r}")


#: Status codes of :class:`BatchStopMonitor` (0: carry on).
_CODES: tuple[Status | None, ...] = (
    None,
    Status.CONVERGED,
    Status.DIVERGED,
    Status.NO_PROGRESS,
    Status.STOPPED,
    Status.TIMEOUT,
)


class BatchStopMonitor:
    """The stop rules' memory for B runs at once, vectorised over the run axis.

    Each run has its own :class:`StopRules`; :meth:`observe` takes the runs' errors at one
    image and returns the status of each (None: carry on). A run's status never depends on
    the other runs. :class:`StopMonitor` is the batch of one.

    Attributes
    ----------
    first_below_s:
        (B,) start (s) of the current stretch below the tolerance, NaN outside one.
    steps_at_first_below:
        (B,) control updates applied before that instant.
    """

    def __init__(self, rules: Sequence[StopRules]) -> None:
        self.rules = list(rules)
        B = len(self.rules)
        self.tol = np.array([r.tolerance_px for r in self.rules])
        self.settle = np.array([r.settle_s for r in self.rules])
        self.t_end = np.array([r.max_time_s - 1e-9 for r in self.rules])
        self.diverge = np.array([r.diverge_factor for r in self.rules])
        n_img = [r.no_progress_images for r in self.rules]
        self.np_images = np.array([-1 if n is None else n for n in n_img], dtype=np.int64)
        self.np_min = np.array([r.no_progress_min_px for r in self.rules])
        self.np_on = self.np_images > 0
        self.any_np = bool(self.np_on.any())
        self.first_below_s = np.full(B, np.nan)
        self.steps_at_first_below = np.zeros(B, dtype=np.int64)
        self.e0 = np.full(B, np.nan)
        self.best = np.full(B, np.inf)
        self.best_at = np.zeros(B, dtype=np.int64)
        self.images = np.zeros(B, dtype=np.int64)
        self._derived()

    def _derived(self) -> None:
        """Constants derived from the rules (the same numbers, computed once)."""
        self.settle_m = self.settle - 1e-9
        self.t_end_min = float(self.t_end.min()) if self.t_end.size else math.inf
        self.e0_set = bool(self.e0.size) and not bool(np.isnan(self.e0).any())
        self.div_lim = self.diverge * self.e0
        #: True when :meth:`observe` may take its short path (see there).
        self.quiet = False

    def take(self, rows: NDArray[np.intp]) -> BatchStopMonitor:
        """The monitor of a subset of the runs (indices ``rows``), with their memory."""
        out = object.__new__(BatchStopMonitor)
        for k, v in self.__dict__.items():
            setattr(out, k, v[rows] if isinstance(v, np.ndarray) else v)
        out.rules = [self.rules[int(i)] for i in rows]
        out.any_np = bool(out.np_on.any())
        out._derived()
        return out

    def observe(
        self,
        t_s: float,
        error_px: Array,
        updates: NDArray[np.int64] | int,
        finished: NDArray[np.bool_] | None = None,
    ) -> NDArray[np.int8] | None:
        """Status codes (B,) at this image (:data:`STATUS_CODES`; 0: carry on); None when
        every run carries on.

        ``t_s``: time of the image (s), the same for every run; ``error_px`` (B,): the
        runs' pixel errors; ``updates``: control updates applied so far; ``finished`` (B,):
        the controller has issued all it will and the robot stands still.
        """
        err = error_px
        tol = self.tol
        if self.quiet and finished is None and t_s < self.t_end_min:
            # No stretch below the tolerance under way, no no-progress rule, before the
            # earliest max time: only a crossing or a divergence can change anything.
            if not ((err < tol) | (err > self.div_lim)).any():
                return None
        below = err < tol
        fb = self.first_below_s
        if not self.e0_set:
            e0 = self.e0
            unset = np.isnan(e0)
            e0[unset] = np.maximum(err, tol)[unset]
            self._derived()
        if below.any():
            start = below & np.isnan(fb)
            fb[start] = t_s
            self.steps_at_first_below = np.where(start, updates, self.steps_at_first_below)
            conv = below & (t_s - fb >= self.settle_m)
            fb[~below] = np.nan
            code = conv.astype(np.int8)
            div = (err > self.div_lim) & ~conv
        else:  # nothing below the tolerance: no stretch, no convergence
            fb.fill(np.nan)
            code = np.zeros(err.shape, dtype=np.int8)
            div = err > self.div_lim
        code[div] = 2
        if self.any_np:
            improved = self.np_on & (err < self.best - self.np_min)
            self.best = np.where(improved, err, self.best)
            self.best_at = np.where(improved, self.images, self.best_at)
            stuck = (
                self.np_on
                & ~improved
                & ~below
                & (self.images - self.best_at >= self.np_images)
                & (code == 0)
            )
            code[stuck] = 3
            self.images = self.images + self.np_on
        if finished is not None:
            code[finished & ~below & (code == 0)] = 4
        if t_s >= self.t_end_min:
            late = (t_s >= self.t_end) & (code == 0)
            code[late & ~np.isnan(fb)] = 1
            code[late & np.isnan(fb)] = 5
        self.quiet = self.e0_set and not self.any_np and bool(np.isnan(fb).all())
        return code

    def message(self, row: int, code: int, t_s: float, error_px: float, name: str = "") -> str:
        """The sentence of run ``row`` ending with ``code`` at ``t_s`` (empty for converged)."""
        r = self.rules[row]
        tol = r.tolerance_px
        err = error_px
        status = _CODES[code]
        if status is Status.DIVERGED:
            return (
                f"pixel error {err:.1f} px grew above {r.diverge_factor:g} times "
                f"the initial {self.e0[row]:.1f} px at t = {t_s:.3f} s"
            )
        if status is Status.NO_PROGRESS:
            return (
                f"pixel error {err:.2f} px at t = {t_s:.3f} s: no improvement of "
                f"{r.no_progress_min_px:g} px on the best {self.best[row]:.2f} px within "
                f"{r.no_progress_images} images (tolerance {tol:g} px)"
            )
        if status is Status.STOPPED:
            return (
                f"{name} finished its open-loop motion; at t = {t_s:.3f} s the "
                f"pixel error is {err:.2f} px (tolerance {tol:g} px)"
            )
        if status is Status.TIMEOUT:
            return (
                f"not converged after {t_s:.2f} s: pixel error {err:.2f} px (tolerance {tol:g} px)"
            )
        return ""


#: The status of each code :meth:`BatchStopMonitor.observe` returns (index 0: carry on).
STATUS_CODES = _CODES


class StopMonitor:
    """The stop rules' memory for one run (:class:`BatchStopMonitor` of one): feed it every
    image with :meth:`observe`.

    Attributes
    ----------
    message:
        Why the run ended (empty for ``converged``: the loop writes that sentence itself).
    """

    def __init__(self, rules: StopRules) -> None:
        self.rules = rules
        self.batch = BatchStopMonitor([rules])
        self.message = ""

    @property
    def first_below_s(self) -> float | None:
        """Start (s) of the current stretch below the tolerance, None outside one."""
        v = float(self.batch.first_below_s[0])
        return None if math.isnan(v) else v

    @property
    def steps_at_first_below(self) -> int:
        """Control updates applied before :attr:`first_below_s`."""
        return int(self.batch.steps_at_first_below[0])

    def observe(
        self, t_s: float, error_px: float, updates: int, *, finished_by: str | None = None
    ) -> Status | None:
        """The status that ends the run at this image, or None to carry on.

        ``t_s``: time of the image (s); ``error_px``: its pixel error; ``updates``: control
        updates applied so far; ``finished_by``: the name of the controller when it has
        issued all it will and the robot stands still (open-loop laws), else None.
        """
        fin = np.array([finished_by is not None])
        codes = self.batch.observe(t_s, np.array([error_px]), updates, fin)
        code = 0 if codes is None else int(codes[0])
        if code:
            self.message = self.batch.message(0, code, t_s, error_px, finished_by or "")
        return _CODES[code]
