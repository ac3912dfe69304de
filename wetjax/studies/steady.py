"""Steady states and solid/fluid phases from window averages (chapters 3 and 4).

:func:`steady` says whether a series of window averages has stopped drifting; :func:`phase`
classifies a window as solid or fluid with a written-down criterion per scene type
(:data:`CRITERIA`). Both work on the :class:`~wetjax.sim.averaging.Averages` of a run (host
arrays), so they cost nothing in the loop.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import InvalidInputError
from ..sim.averaging import Averages


class SteadyVerdict(NamedTuple):
    """``steady``: True where the last ``windows`` window means show no drift: the fitted slope
    is within ``z`` standard errors of 0 (per replica for a batch). ``slope`` per unit time and
    its standard error; ``windows``: how many windows the fit used."""

    steady: np.ndarray
    slope: np.ndarray
    slope_error: np.ndarray
    windows: int


def drift_test(time, mean, error, z: float = 2.0, correlated: bool = False) -> SteadyVerdict:
    """Weighted least-squares slope of ``mean`` against ``time`` (last axis: windows), weights
    1/error^2. The slope's standard error is the larger of the propagated window errors and the
    scatter of the residuals (so underestimated errors cannot make a drift look significant).
    ``correlated``: the windows' fluctuations may outlast a window (a slow flow, a dense layer
    that rearranges now and then); the error is then inflated by the AR(1) factor
    sqrt((1 + r) / (1 - r)) with r the lag-1 autocorrelation of the residuals (r > 0 only),
    the number of independent windows being n (1 - r) / (1 + r)."""
    t = np.asarray(time, float)
    y = np.asarray(mean, float)
    e = np.asarray(error, float)
    n = y.shape[-1]
    if n < 3:
        raise InvalidInputError(f"a drift test needs at least 3 windows, got {n}")
    scale = np.maximum(np.nanmax(np.abs(y), axis=-1, keepdims=True), 1e-300)
    e = np.maximum(np.nan_to_num(e, nan=0.0), 1e-12 * scale)
    w = 1.0 / e**2
    tm = np.sum(w * t, -1, keepdims=True) / np.sum(w, -1, keepdims=True)
    ym = np.sum(w * y, -1, keepdims=True) / np.sum(w, -1, keepdims=True)
    sxx = np.sum(w * (t - tm) ** 2, -1)
    slope = np.sum(w * (t - tm) * (y - ym), -1) / sxx
    propagated = np.sqrt(1.0 / sxx)
    resid = y - ym - slope[..., None] * (t - tm)
    chi2 = np.sum(w * resid**2, -1) / max(n - 2, 1)
    slope_error = propagated * np.sqrt(np.maximum(chi2, 1.0))
    if correlated:
        slope_error = slope_error * ar1_inflation(resid)
    return SteadyVerdict(np.abs(slope) <= z * slope_error, slope, slope_error, n)


def ar1_inflation(residuals) -> np.ndarray:
    """sqrt((1 + r) / (1 - r)) for the lag-1 autocorrelation r of ``residuals`` (last axis),
    clipped to 0 <= r <= 0.9: the factor by which correlated fluctuations widen the error of a
    mean or a slope."""
    x = np.asarray(residuals, float)
    x = x - x.mean(-1, keepdims=True)
    den = np.sum(x * x, -1)
    r = np.where(den > 0, np.sum(x[..., 1:] * x[..., :-1], -1) / np.where(den > 0, den, 1.0), 0.0)
    r = np.clip(r, 0.0, 0.9)
    return np.sqrt((1 + r) / (1 - r))


def steady(averages: Averages, quantity: str, last: int = 5, z: float = 2.0) -> SteadyVerdict:
    """Whether the last ``last`` windows of a scalar ``quantity`` (e.g. ``kinetic_energy``,
    ``delta_vy``, ``downhill_velocity``) have stopped drifting (:func:`drift_test`)."""
    if quantity not in averages.mean:
        raise InvalidInputError(f"{quantity!r} was not averaged; averaged: {list(averages.mean)}")
    if averages.windows < last:
        raise InvalidInputError(f"steady() wants the last {last} windows, the run has "
                                f"{averages.windows}")
    mean = averages.mean[quantity]
    if mean.ndim != (2 if averages.batched else 1):
        raise InvalidInputError(f"steady() tests a scalar quantity; {quantity} has shape "
                                f"{mean.shape[1 + averages.batched:]} per window")
    mid = 0.5 * (averages.time_start + averages.time_end)
    sl = slice(-last, None)
    return drift_test(mid[..., sl], mean[..., sl], averages.error[quantity][..., sl], z)


class Criterion(NamedTuple):
    """A solid/fluid criterion: fluid where ``|<quantity>| > threshold`` and the mean is more
    than ``z`` standard errors from 0."""

    quantity: str
    threshold: float
    z: float = 3.0
    reason: str = ""


CRITERIA = {
    "driven_box": Criterion(
        "delta_vy", 0.05, 3.0,
        "eq. 4.2: a solid moves as a rigid body, Delta v_y = 0; the fluid branch of Fig. 4.7 "
        "ends at Delta v_y ~ 0.3 (the thesis's cubic fit at F_c = 8.75e-3), so 0.05 lies well "
        "between the branches"),
    "channel": Criterion(
        "downhill_velocity", 0.05, 3.0,
        "a solid pile creeps elastically (mean downhill velocity ~0); the flowing states of "
        "chapter 3 move at V ~ 1-15, so 0.05 separates them by orders of magnitude"),
    "rupture_rate": Criterion(
        "rupture_rate", 0.05, 3.0,
        "section 4.2.5: the rupture frequency drops by more than two orders of magnitude from "
        "the fluid to the solid state"),
}


def phase(averages: Averages, criterion: str | Criterion, window: int = -1) -> np.ndarray:
    """True (fluid) or False (solid) for window ``window`` (per replica for a batch), by
    ``criterion``: a key of :data:`CRITERIA` or a :class:`Criterion`."""
    c = CRITERIA.get(criterion) if isinstance(criterion, str) else criterion
    if not isinstance(c, Criterion):
        raise InvalidInputError(f"unknown criterion {criterion!r}; choose from {sorted(CRITERIA)}"
                                " or pass a wetjax.studies.steady.Criterion")
    if c.quantity not in averages.mean:
        raise InvalidInputError(f"the criterion reads {c.quantity!r}, which was not averaged "
                                f"(averaged: {list(averages.mean)})")
    if averages.windows == 0:
        raise InvalidInputError("no window finished: the run was shorter than Average.window")
    ax = 1 if averages.batched else 0
    mean = np.take(averages.mean[c.quantity], window, axis=ax)
    err = np.take(averages.error[c.quantity], window, axis=ax)
    return (np.abs(mean) > c.threshold) & (np.abs(mean) > c.z * err)


class SteadyRun(NamedTuple):
    """The result of :func:`until_steady`: the final state, every window's averages, the
    drift verdict of the last test, and whether every replica became steady."""

    state: object
    averages: Averages
    verdict: SteadyVerdict | None
    reached: bool


def until_steady(scene, state, params, average, quantity: str, *, last: int = 5,
                 z: float = 2.0, max_windows: int = 100, record=None,
                 chunk_steps: int = 10_000, progress: bool = False) -> SteadyRun:
    """Run window after window of ``average`` until the last ``last`` window means of the
    scalar ``quantity`` stop drifting (:func:`steady`; every replica for a batch), or
    ``max_windows`` windows have run (``reached`` is then False). The windows continue one
    another (one :class:`~wetjax.sim.averaging.Averager`), so the result is the same as one long
    run stopped at that window."""
    from ..sim import runner  # the step's modules, loaded when the protocol runs
    from ..sim.averaging import Average

    if not isinstance(average, Average):
        raise InvalidInputError("until_steady needs a wetjax.Average")
    if quantity not in average.quantities:
        raise InvalidInputError(f"{quantity!r} is not among the Average's quantities")
    if isinstance(last, bool) or not isinstance(last, int) or last < 3:
        raise InvalidInputError(f"last must be an integer >= 3 windows, got {last!r}")
    if isinstance(max_windows, bool) or not isinstance(max_windows, int) or max_windows < last:
        raise InvalidInputError(f"max_windows must be an integer >= last = {last}")
    record = runner.checked_record(scene, record)
    averager = runner.averager_for(scene, state, params, average.window, record, average)
    verdict = None
    for w in range(max_windows):
        state = runner.run(scene, state, params, average.window, record,
                           chunk_steps=chunk_steps, progress=progress, average=averager).state
        if w + 1 >= last:
            verdict = steady(averager.finished, quantity, last=last, z=z)
            if np.all(verdict.steady):
                return SteadyRun(state, averager.finished, verdict, True)
    return SteadyRun(state, averager.finished, verdict, False)
